"""Models, runs and detections."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labeling.errors import NotFound, ValidationError
from labeling.store import Store


def test_activate_is_exclusive_per_task(tmp_path: Path) -> None:
    a, b = Store.open(tmp_path / "m.db"), Store.open(tmp_path / "m.db")
    m1 = a.models.add("detector", "context_frcnn", "resnet50", ["person"], "c1.pt",
                     metrics={"map50": 0.4}, config={"epochs": 2})
    m2 = a.models.add("detector", "frcnn", "resnet50", ["person"], "c2.pt", parent_id=m1)
    s1 = a.models.add("stixels", "stixelnet", None, [], "s.pt")
    a.models.activate(m1)
    a.models.activate(s1)
    b.models.activate(m2)  # another client switches the detector
    assert a.models.active("detector")["id"] == m2
    assert a.models.active("stixels")["id"] == s1
    assert [m["active"] for m in a.models.find("detector")] == [False, True]
    assert a.models.get(m1)["metrics"] == {"map50": 0.4} and a.models.get(m2)["parent_id"] == m1
    assert a.models.active("none") is None
    assert a.info()["active_models"] == {"detector": m2, "stixels": s1}
    with pytest.raises(NotFound):
        a.models.activate(999)
    assert a.models.active("detector")["id"] == m2
    with pytest.raises(ValidationError, match="'segmenter'"):
        a.models.add("segmenter", "x", None, [], None)
    assert a.models.update(m1, metrics={"map50": 0.5})["metrics"] == {"map50": 0.5}
    a.close()
    b.close()


def test_runs_and_detections(store: Store) -> None:
    img = store.images.add(np.zeros((20, 30, 3), np.uint8))
    m = store.models.add("detector", "frcnn", "resnet50", store.classes.names(), "c.pt")
    r = store.runs.add(m, "detect", params={"thr": 0.5})
    n = store.detections.add(r, img, [
        {"class_name": "person", "x1": 1, "y1": 2, "x2": 10, "y2": 12, "score": 0.9},
        {"class_id": 1, "x1": 0, "y1": 0, "x2": 5, "y2": 5, "score": np.float32(0.3)},
    ])
    assert n == 2
    dets = store.detections.of_run(r)
    assert [d["class_name"] for d in dets] == ["person", "escalator"]
    assert dets[1]["score"] == pytest.approx(0.3)
    store.detections.update(dets[0]["id"], distance_m=0.42, distance_method="median",
                           zone="red", x=0.1, y=0.0, z=0.42, bearing=-0.2)
    d = store.detections.get(dets[0]["id"])
    assert (d["distance_m"], d["zone"], d["z"]) == (0.42, "red", 0.42)
    with pytest.raises(ValidationError, match="'purple'"):
        store.detections.update(d["id"], zone="purple")
    with pytest.raises(ValidationError, match="'sofa'"):
        store.detections.add(r, img, [{"class_name": "sofa", "x1": 0, "y1": 0, "x2": 1,
                                       "y2": 1, "score": 1}])
    assert len(store.detections.of_run(r, image_id=img)) == 2
    store.runs.finish(r, {"images": 1})
    run = store.runs.get(r)
    assert run["state"] == "done" and run["metrics"] == {"images": 1}
    assert run["params"] == {"thr": 0.5} and run["finished"] is not None
    assert [x["id"] for x in store.runs.find(kind="detect")] == [r]
    assert store.runs.find(kind="distance") == []
    store.classes.merge("escalator", "person")
    assert {d["class_name"] for d in store.detections.of_run(r)} == {"person"}
