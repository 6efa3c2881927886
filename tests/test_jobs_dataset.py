"""The `import` and `export` job kinds, run by a worker on real files; a killed import leaves
the store as it was."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.jobs.worker import Worker
from labeling.store import Store

formats = pytest.importorskip("labeling.formats", reason="labeling.formats not written yet")
if not hasattr(formats, "read_dataset"):
    pytest.skip("labeling.formats.read_dataset not available yet", allow_module_level=True)


def _coco(tmp: Path, class_name: str = "staircase", n: int = 3) -> Path:
    images = tmp / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    entries, anns = [], []
    for i in range(n):
        img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
        cv2.imwrite(str(images / f"im{i}.png"), img)
        entries.append({"id": i + 1, "file_name": f"im{i}.png", "width": 64, "height": 48})
        anns.append({"id": i + 1, "image_id": i + 1, "category_id": 1,
                     "bbox": [4 + i % 30, 5, 20, 10], "area": 200, "iscrowd": 0})
    path = tmp / "ann.json"
    path.write_text(json.dumps({"images": entries, "annotations": anns,
                                "categories": [{"id": 1, "name": class_name}]}))
    return path


def _dataset_info(store: Store) -> dict:
    """store.info() without the job counts (the jobs themselves are expected to change)."""
    info = dict(store.info())
    info.pop("jobs_per_state", None)
    info["tables"] = {k: v for k, v in info["tables"].items() if k != "jobs"}
    return info


def _work(db: Path) -> None:
    Worker(db, worker_id="t", lease_s=10, poll_s=0.05,
           kinds=["import", "export"]).run_until_idle()


def test_import_job_writes_rows_and_export_job_writes_files(tmp_path):
    ann = _coco(tmp_path)
    db = tmp_path / "d.db"
    store = Store.open(db)
    jid = store.jobs.enqueue("import", {"format": "coco", "path": str(ann),
                                       "images": str(tmp_path / "images")})
    _work(db)
    job = store.jobs.get(jid)
    assert job["state"] == "done", job["error"]
    assert job["progress"] == 1.0 and "read 3 images, 3 boxes" in job["log"]
    images = store.images.find()
    assert len(images) == 3
    assert sum(len(store.boxes.of_image(im["id"])) for im in images) == 3

    out = tmp_path / "out"
    ej = store.jobs.enqueue("export", {"format": "coco", "out_dir": str(out)})
    _work(db)
    job = store.jobs.get(ej)
    assert job["state"] == "done", job["error"]
    assert job["result"]["images"] == 3 and job["result"]["boxes"] == 3
    written = list(out.rglob("*.json"))
    assert written, "export wrote no annotation file"
    data = json.loads(written[0].read_text())
    assert len(data["annotations"]) == 3
    store.close()


def test_bad_import_fails_once_and_changes_nothing(tmp_path):
    ann = _coco(tmp_path, class_name="not_a_known_class")
    db = tmp_path / "d.db"
    store = Store.open(db)
    before = _dataset_info(store)
    jid = store.jobs.enqueue("import", {"format": "coco", "path": str(ann),
                                       "images": str(tmp_path / "images")})
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    jid2 = store.jobs.enqueue("import", {"format": "coco", "path": str(broken)})
    _work(db)
    job = store.jobs.get(jid)
    assert job["state"] == "failed" and job["attempts"] == 1  # bad input: no retry
    assert "not_a_known_class" in job["error"]
    job2 = store.jobs.get(jid2)
    assert job2["state"] == "failed" and "broken.json" in job2["error"]
    assert _dataset_info(store) == before
    store.close()


def test_import_job_with_add_classes(tmp_path):
    ann = _coco(tmp_path, class_name="wet_floor")
    db = tmp_path / "d.db"
    store = Store.open(db)
    jid = store.jobs.enqueue("import", {"format": "coco", "path": str(ann),
                                       "images": str(tmp_path / "images"),
                                       "add_classes": True})
    _work(db)
    assert store.jobs.get(jid)["state"] == "done", store.jobs.get(jid)["error"]
    assert "wet_floor" in [c["name"] for c in store.classes.all()]
    store.close()


def _write_lock_held(db: Path) -> bool:
    """Whether another connection holds the database's write lock (an open write
    transaction): a BEGIN IMMEDIATE that may not wait fails."""
    import sqlite3

    probe = sqlite3.connect(db, timeout=0, isolation_level=None)
    try:
        probe.execute("BEGIN IMMEDIATE")
        probe.execute("ROLLBACK")
        return False
    except sqlite3.OperationalError:
        return True
    finally:
        probe.close()


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs /proc")
def test_an_import_killed_mid_transaction_leaves_the_store_unchanged(tmp_path):
    """SIGKILL (the OOM killer) hits the job process while its import transaction is open:
    SQLite drops the uncommitted rows, the job fails (its one attempt), and a retry imports
    everything from a clean start."""
    import os
    import signal
    import subprocess
    import sys
    import time

    n = 3000  # enough files that the rows take a moment to write
    ann = _coco(tmp_path, n=n)
    db = tmp_path / "d.db"
    store = Store.open(db)
    before = _dataset_info(store)
    jid = store.jobs.enqueue("import", {"format": "coco", "path": str(ann),
                                       "images": str(tmp_path / "images")}, max_attempts=1)
    worker = subprocess.Popen([sys.executable, "-m", "app.cli.main", "--db", str(db), "worker",
                               "--kinds", "import", "--poll", "0.05", "--until-idle"],
                              cwd=Path(__file__).resolve().parents[1])
    try:
        deadline = time.monotonic() + 60
        killed = False
        while time.monotonic() < deadline and not killed:
            job = store.jobs.get(jid)
            if job["state"] != "queued" and job["state"] != "running":
                break
            if job["state"] == "running" and job["progress"] >= 0.4 and \
                    _write_lock_held(db) and (time.sleep(0.05) or _write_lock_held(db)):
                for pid in _job_processes(db):
                    os.kill(pid, signal.SIGKILL)
                    killed = True
            time.sleep(0.01)
        assert killed, f"never saw the import's transaction open: {store.jobs.get(jid)}"
        assert worker.wait(60) == 0
    finally:
        if worker.poll() is None:
            worker.kill()
    job = store.jobs.get(jid)
    assert job["state"] == "failed" and job["error"] == "job process killed by SIGKILL", job
    assert _dataset_info(store) == before  # no image, box or class row of the import
    store.jobs.retry(jid)
    _work(db)
    assert store.jobs.get(jid)["state"] == "done"
    assert store.images.count() == n
    store.close()


def _job_processes(db: Path) -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmd = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"app.jobs.job_process" in cmd and str(db).encode() in cmd:
                pids.append(int(proc.name))
    return pids
