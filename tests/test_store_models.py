"""Models, runs and detections."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labeling.errors import NotFound, ValidationError
from labeling.store import Store


def test_activate_is_exclusive_per_task(tmp_path: Path) -> None:
    a, b = Store.open(tmp_path / "m.db"), Store.open(tmp_path / "m.db")
    m1 = a.add_model("detector", "context_frcnn", "resnet50", ["person"], "c1.pt",
                     metrics={"map50": 0.4}, config={"epochs": 2})
    m2 = a.add_model("detector", "frcnn", "resnet50", ["person"], "c2.pt", parent_id=m1)
    s1 = a.add_model("stixels", "stixelnet", None, [], "s.pt")
    a.activate_model(m1)
    a.activate_model(s1)
    b.activate_model(m2)  # another client switches the detector
    assert a.active_model("detector")["id"] == m2
    assert a.active_model("stixels")["id"] == s1
    assert [m["active"] for m in a.models("detector")] == [False, True]
    assert a.model(m1)["metrics"] == {"map50": 0.4} and a.model(m2)["parent_id"] == m1
    assert a.active_model("none") is None
    assert a.info()["active_models"] == {"detector": m2, "stixels": s1}
    with pytest.raises(NotFound):
        a.activate_model(999)
    assert a.active_model("detector")["id"] == m2
    with pytest.raises(ValidationError, match="'segmenter'"):
        a.add_model("segmenter", "x", None, [], None)
    assert a.update_model(m1, metrics={"map50": 0.5})["metrics"] == {"map50": 0.5}
    a.close()
    b.close()


def test_runs_and_detections(store: Store) -> None:
    img = store.add_image(np.zeros((20, 30, 3), np.uint8))
    m = store.add_model("detector", "frcnn", "resnet50", store.class_names(), "c.pt")
    r = store.add_run(m, "detect", params={"thr": 0.5})
    n = store.add_detections(r, img, [
        {"class_name": "person", "x1": 1, "y1": 2, "x2": 10, "y2": 12, "score": 0.9},
        {"class_id": 1, "x1": 0, "y1": 0, "x2": 5, "y2": 5, "score": np.float32(0.3)},
    ])
    assert n == 2
    dets = store.detections(r)
    assert [d["class_name"] for d in dets] == ["person", "escalator"]
    assert dets[1]["score"] == pytest.approx(0.3)
    store.update_detection(dets[0]["id"], distance_m=0.42, distance_method="median",
                           zone="red", x=0.1, y=0.0, z=0.42, bearing=-0.2)
    d = store.detection(dets[0]["id"])
    assert (d["distance_m"], d["zone"], d["z"]) == (0.42, "red", 0.42)
    with pytest.raises(ValidationError, match="'purple'"):
        store.update_detection(d["id"], zone="purple")
    with pytest.raises(ValidationError, match="'sofa'"):
        store.add_detections(r, img, [{"class_name": "sofa", "x1": 0, "y1": 0, "x2": 1,
                                       "y2": 1, "score": 1}])
    assert len(store.detections(r, image_id=img)) == 2
    store.finish_run(r, {"images": 1})
    run = store.run(r)
    assert run["state"] == "done" and run["metrics"] == {"images": 1}
    assert run["params"] == {"thr": 0.5} and run["finished"] is not None
    assert [x["id"] for x in store.runs(kind="detect")] == [r]
    assert store.runs(kind="distance") == []
    store.merge_classes("escalator", "person")
    assert {d["class_name"] for d in store.detections(r)} == {"person"}
