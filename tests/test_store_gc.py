"""`hazardnav gc` and the start-up clean-up (issue [safe] 1): a killed import's staged files
are removed, a running import's never are; orphaned media and finished jobs' intermediate
checkpoints are reported (dry run, with bytes) and removed with --apply; a job that is done
loses its intermediate checkpoints at once unless it asked to keep them. Real processes
(kill -9 included), a real store file, the real CLI entry point."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli.main import main
from app.jobs.worker import Worker
from labeling import media_gc, media_staging
from labeling.media_copier import MIN_ITEMS, worth_it
from labeling.media_gc import prune_finished_job
from labeling.store import Store

REPO = Path(__file__).resolve().parents[1]

IMPORT = """
import sys
from pathlib import Path
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store
files = sorted(Path(sys.argv[2]).glob("*.png"))
recs = DatasetRecords(classes=["person"], images=[
    ImageRecord(name=f.name, width=16, height=12, file=f, boxes=[BoxRecord("person", 1, 1, 8, 9)])
    for f in files])
store = Store.open(sys.argv[1])
print(store.import_records(recs, add_classes=True)["images"])
"""


def _sources(folder: Path, n: int = MIN_ITEMS) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    base = np.random.default_rng(1).integers(0, 255, (12, 16, 3), np.uint8)
    for k in range(n):
        a = base.copy()
        a[0, 0] = (k % 256, k // 256, 1)
        (folder / f"im{k:04d}.png").write_bytes(cv2.imencode(".png", a)[1].tobytes())
    return folder


def _staged(media_dir: Path) -> list[Path]:
    return [p for p in (media_dir / media_staging.STAGING).rglob("*") if p.is_file()]


@pytest.mark.skipif(not worth_it(MIN_ITEMS), reason="one CPU: imports never stage")
def test_a_live_import_keeps_its_staging_and_a_killed_one_loses_it(tmp_path: Path) -> None:
    """An import held before its transaction (another connection has the write lock) has
    staged every file: neither opening the store nor a clean-up touches them. Killed with
    its helper (kill -9), it leaves them; the next Store.open removes them."""
    db = tmp_path / "s.db"
    Store.open(db).close()
    src = _sources(tmp_path / "src")
    holder = Store.open(db)
    proc = None
    try:
        with holder.atomic():  # the write lock: the import stages, then waits
            proc = subprocess.Popen([sys.executable, "-c", IMPORT, str(db), str(src)],
                                    env={**os.environ, "PYTHONPATH": str(REPO)},
                                    start_new_session=True, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE)
            t0 = time.monotonic()
            while len([p for p in _staged(holder.media_dir) if p.suffix == ".png"]) < MIN_ITEMS:
                assert proc.poll() is None, proc.communicate()
                assert time.monotonic() - t0 < 60, "the import never staged its files"
                time.sleep(0.02)
            Store.open(db).close()  # the start-up clean-up
            report = media_gc.collect(holder, apply=True)  # (inside our transaction)
            assert report.staging == []
            assert len([p for p in _staged(holder.media_dir) if p.suffix == ".png"]) == MIN_ITEMS
            os.killpg(proc.pid, signal.SIGKILL)  # the import and its helper process
            proc.wait(30)
            time.sleep(0.1)
        left = _staged(holder.media_dir)
        assert len([p for p in left if p.suffix == ".png"]) == MIN_ITEMS
        found = media_staging.remove_stale(holder.media_dir, apply=False)  # a dry run
        assert len(found) == 1 and found[0][1] >= sum(p.stat().st_size for p in left
                                                     if p.suffix == ".png")
        assert _staged(holder.media_dir)  # (still there)
        Store.open(db).close()
        assert _staged(holder.media_dir) == []
        assert holder.images.count() == 0
    finally:
        holder.close()
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_a_staging_folder_is_stale_only_when_its_lock_is_free(tmp_path: Path) -> None:
    media = tmp_path / "m"
    live = media_staging.Staging.create(media)
    (live.folder / "a.png").write_bytes(b"x" * 10)
    dead = media_staging.Staging.create(media)
    (dead.folder / "b.png").write_bytes(b"y" * 20)
    os.close(dead.fd)  # as if its process died: the lock is gone, the files are not
    lockless = media_staging.staging_root(media) / "1-deadbeef"
    lockless.mkdir()
    (lockless / "c.png").write_bytes(b"z" * 5)
    found = dict((p.name, n) for p, n in media_staging.remove_stale(media))
    assert found == {dead.folder.name: 20, "1-deadbeef": 5}
    assert (live.folder / "a.png").is_file() and not dead.folder.exists()
    assert not dead.lock_path.exists() and not lockless.exists()
    live.close()
    assert not live.folder.exists() and not live.lock_path.exists()
    assert media_staging.remove_stale(media) == []


CHECKPOINTS = (("best.pt", 300), ("last.pt", 300), ("snap_100.pt", 1000), ("cand_200.pt", 1000),
               ("last.pt.tmp", 50), ("notes.json", 7))


def _names(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def test_a_done_job_keeps_best_and_last_only_unless_asked(tmp_path: Path) -> None:
    """The worker prunes a done job's folder; a failed one keeps everything (a retry resumes
    from it). The files are what training leaves; the job is the real `sleep` kind (each job
    runs in its own process, which only knows the package's kinds)."""
    db = tmp_path / "jobs.db"
    store = Store.open(db)
    plain = store.jobs.enqueue("sleep", {"steps": 1, "step_s": 0})
    failed = store.jobs.enqueue("sleep", {"steps": 1, "step_s": 0, "fail_at": 0,
                                         "permanent": True}, max_attempts=1)
    jobs = store.media_dir / "jobs"
    for job in (plain, failed):
        (jobs / str(job)).mkdir(parents=True)
        for name, size in CHECKPOINTS:
            (jobs / str(job) / name).write_bytes(b"x" * size)
    Worker(db, worker_id="t", lease_s=10, poll_s=0.05, kinds=["sleep"]).run_until_idle()
    assert store.jobs.get(plain)["state"] == "done" and store.jobs.get(failed)["state"] == "failed"
    assert _names(jobs / str(plain)) == {"best.pt", "last.pt", "notes.json",
                                         "sleep_checkpoint.json"}
    everything = {name for name, _ in CHECKPOINTS}
    assert everything <= _names(jobs / str(failed))
    store.close()

    kept = tmp_path / "kept"
    kept.mkdir()
    for name, size in CHECKPOINTS:
        (kept / name).write_bytes(b"x" * size)
    assert prune_finished_job(kept, {"keep_checkpoints": True}) == []
    assert _names(kept) == everything
    assert {n for n, _ in ((Path(p).name, b) for p, b in prune_finished_job(kept, {}))} == {
        "snap_100.pt", "cand_200.pt", "last.pt.tmp"}


def test_gc_command_reports_bytes_and_removes_only_with_apply(tmp_path: Path, capsys) -> None:
    db = tmp_path / "g.db"
    store = Store.open(db)
    a = store.images.add(np.full((8, 8, 3), 1, np.uint8))
    store.images.add(np.full((8, 8, 3), 2, np.uint8))
    orphan = Path(store.images.get(a)["path"])
    store.images.delete(a)
    job = store.jobs.enqueue("sleep", {})
    store.jobs.claim("w", lease_s=10)
    store.jobs.finish(job, "w", {})
    work = store.media_dir / "jobs" / str(job)
    work.mkdir(parents=True)
    for name in ("best.pt", "last.pt", "epoch_3.pt"):
        (work / name).write_bytes(b"w" * 4096)
    store.close()

    assert main(["--db", str(db), "gc"]) == 0
    out = capsys.readouterr().out
    size = orphan.stat().st_size
    assert f"would remove 1 orphaned media file (no image row names them): {size} bytes" in out
    assert "would remove 1 intermediate checkpoint (of finished jobs" in out and "4.0 KiB" in out
    assert "--apply" in out
    assert orphan.is_file() and (work / "epoch_3.pt").is_file()  # a dry run

    assert main(["--db", str(db), "gc", "--keep-checkpoints", "--apply", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["applied"] and report["totals"]["orphans"] == {"files": 1, "bytes": size}
    assert report["checkpoints"] == []
    assert not orphan.exists() and (work / "epoch_3.pt").is_file()

    assert main(["--db", str(db), "gc", "--apply"]) == 0
    assert "removed 1 intermediate checkpoint " in capsys.readouterr().out
    assert _names(work) == {"best.pt", "last.pt"}
    assert main(["--db", str(db), "check"]) == 0  # the image still stored is intact
