"""A media clean-up in another process never deletes files a running import is about to commit.

A large import (from MIN_ITEMS image files) has a helper process write its media files while
the rows are checked, before the import holds SQLite's write lock; a clean-up (`gc_media`,
which a failed bag import runs) in another process must still leave every one of them in place
(issue [safe] 1). Real processes, a real store file, real PNG files.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from labeling.media_copier import MIN_ITEMS, worth_it
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store
from labeling.store_import_scan import scannable

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not worth_it(MIN_ITEMS),
                                reason="one CPU: imports never start a helper process")

W, H = 16, 12

# The clean-up loop of the other process: gc_media as fast as it can (with a breath between
# passes so the import can take the write lock), until its stop file appears.
GC_LOOP = """
import sys, time
from pathlib import Path
from labeling.store import Store
store = Store.open(sys.argv[1], create=False)
ready, stop = Path(sys.argv[2]), Path(sys.argv[3])
passes = 0
while not stop.exists():
    store.gc_media()
    passes += 1
    if passes == 1:
        ready.touch()
    time.sleep(0.01)
store.close()
print(passes)
"""


def _records(folder: Path, round_no: int, n: int = MIN_ITEMS) -> DatasetRecords:
    """n distinct tiny PNG files (distinct per round too), one box each."""
    folder.mkdir(parents=True, exist_ok=True)
    base = np.random.default_rng(round_no).integers(0, 255, (H, W, 3), np.uint8)
    imgs = []
    for k in range(n):
        a = base.copy()
        a[0, 0] = (k % 256, k // 256, round_no % 256)
        f = folder / f"r{round_no:02d}_{k:04d}.png"
        f.write_bytes(cv2.imencode(".png", a)[1].tobytes())
        imgs.append(ImageRecord(name=f.name, width=W, height=H, file=f,
                                boxes=[BoxRecord("person", 1, 1, 8, 9)]))
    return DatasetRecords(classes=["person"], images=imgs)


def _every_file_is_there(store: Store) -> tuple[int, list[str]]:
    """(rows checked, problems): every image row's file exists and holds its sha256."""
    bad = []
    rows = store.db.execute("SELECT id, sha256, file FROM images").fetchall()
    for iid, sha, rel in rows:
        p = store.media_dir / rel
        if not p.is_file():
            bad.append(f"image {iid}: {rel} missing")
        elif hashlib.sha256(p.read_bytes()).hexdigest() != sha:
            bad.append(f"image {iid}: {rel} does not hold its sha256")
    return len(rows), bad


def test_concurrent_gc_loop_never_loses_an_imported_file(tmp_path: Path) -> None:
    """Imports of MIN_ITEMS new files, round after round, while another process runs the
    clean-up in a loop: afterwards every row's file is there with its bytes."""
    db = tmp_path / "race.db"
    store = Store.open(db)
    ready, stop = tmp_path / "gc.ready", tmp_path / "gc.stop"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    gc = subprocess.Popen([sys.executable, "-c", GC_LOOP, str(db), str(ready), str(stop)],
                          env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not ready.exists():
            assert gc.poll() is None, gc.communicate()[1]
            assert time.monotonic() - t0 < 60, "the clean-up process did not start"
            time.sleep(0.01)
        rounds = 8
        for r in range(rounds):
            recs = _records(tmp_path / "src", r)
            assert scannable(recs.images)  # the helper-process path
            counts = store.import_records(recs)
            assert counts["images"] == MIN_ITEMS
            n, bad = _every_file_is_there(store)
            assert n == (r + 1) * MIN_ITEMS
            assert not bad, f"round {r}: {len(bad)} files lost, e.g. {bad[:3]}"
    finally:
        stop.touch()
        out, err = gc.communicate(timeout=60)
        store.close()
    assert gc.returncode == 0, err
    assert int(out.strip()) > rounds  # the clean-up really ran throughout


def test_gc_between_the_helpers_writes_and_the_commit_keeps_every_file(tmp_path: Path) -> None:
    """The exact interleaving, made certain: another connection holds the write lock while the
    import's helper writes every file; a clean-up then runs under that lock, before the import
    can take it; the import commits afterwards and every row's file is there."""
    db = tmp_path / "race.db"
    store = Store.open(db)
    other = Store.open(db)
    recs = _records(tmp_path / "src", 0)
    result: dict = {}

    def run_import() -> None:
        try:
            result["counts"] = store.import_records(recs)
        except BaseException as e:  # noqa: BLE001 - reported by the test below
            result["error"] = e

    try:
        with other.atomic():  # the write lock: the import's rows wait for it
            t = threading.Thread(target=run_import)
            t.start()
            t0 = time.monotonic()
            while len([p for p in store.media_dir.rglob("*.png")]) < MIN_ITEMS:
                assert t.is_alive() and time.monotonic() - t0 < 60, result
                time.sleep(0.01)
            other.gc_media()  # a clean-up while the import is between files and rows
        t.join(60)
        assert "error" not in result, result.get("error")
        assert result["counts"]["images"] == MIN_ITEMS
        n, bad = _every_file_is_there(store)
        assert n == MIN_ITEMS and not bad, f"{len(bad)} files lost, e.g. {bad[:3]}"
    finally:
        other.close()
        store.close()
