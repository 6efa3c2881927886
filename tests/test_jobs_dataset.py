"""The `import` and `export` job kinds, run by a worker on real files."""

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


def _coco(tmp: Path, class_name: str = "staircase") -> Path:
    images = tmp / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    entries, anns = [], []
    for i in range(3):
        img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
        cv2.imwrite(str(images / f"im{i}.png"), img)
        entries.append({"id": i + 1, "file_name": f"im{i}.png", "width": 64, "height": 48})
        anns.append({"id": i + 1, "image_id": i + 1, "category_id": 1,
                     "bbox": [4 + i, 5, 20, 10], "area": 200, "iscrowd": 0})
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
    jid = store.enqueue_job("import", {"format": "coco", "path": str(ann),
                                       "images": str(tmp_path / "images")})
    _work(db)
    job = store.job(jid)
    assert job["state"] == "done", job["error"]
    assert job["progress"] == 1.0 and "read 3 images, 3 boxes" in job["log"]
    images = store.list_images()
    assert len(images) == 3
    assert sum(len(store.boxes(im["id"])) for im in images) == 3

    out = tmp_path / "out"
    ej = store.enqueue_job("export", {"format": "coco", "out_dir": str(out)})
    _work(db)
    job = store.job(ej)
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
    jid = store.enqueue_job("import", {"format": "coco", "path": str(ann),
                                       "images": str(tmp_path / "images")})
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    jid2 = store.enqueue_job("import", {"format": "coco", "path": str(broken)})
    _work(db)
    job = store.job(jid)
    assert job["state"] == "failed" and job["attempts"] == 1  # bad input: no retry
    assert "not_a_known_class" in job["error"]
    job2 = store.job(jid2)
    assert job2["state"] == "failed" and "broken.json" in job2["error"]
    assert _dataset_info(store) == before
    store.close()


def test_import_job_with_add_classes(tmp_path):
    ann = _coco(tmp_path, class_name="wet_floor")
    db = tmp_path / "d.db"
    store = Store.open(db)
    jid = store.enqueue_job("import", {"format": "coco", "path": str(ann),
                                       "images": str(tmp_path / "images"),
                                       "add_classes": True})
    _work(db)
    assert store.job(jid)["state"] == "done", store.job(jid)["error"]
    assert "wet_floor" in [c["name"] for c in store.classes()]
    store.close()
