"""Review's matching of a run's detections to ground truth (TP / FP / FN / wrong class) and the
run statistics behind its metrics table and plots, on a real store."""

from __future__ import annotations

import numpy as np

from app.ui.review import match_detections, metrics_markdown, run_statistics


def _box(c, x1, y1, x2, y2, score=None):
    return {"class_name": c, "x1": x1, "y1": y1, "x2": x2, "y2": y2, "score": score}


def test_match_kinds():
    gts = [_box("person", 10, 10, 50, 90), _box("elevator", 100, 10, 200, 200),
           _box("staircase", 300, 300, 400, 400)]
    dets = [_box("person", 12, 12, 50, 88, 0.9),        # TP
            _box("glass_door", 102, 12, 198, 190, 0.8),  # wrong class on the elevator
            _box("person", 500, 10, 540, 60, 0.7)]       # FP
    kinds = sorted(m["kind"] for m in match_detections(dets, gts))
    assert kinds == ["fn", "fp", "tp", "wrong_class"]


def test_same_class_preferred_and_each_truth_used_once():
    gts = [_box("person", 0, 0, 100, 100)]
    dets = [_box("person", 0, 0, 100, 100, 0.6), _box("person", 2, 2, 100, 100, 0.9)]
    m = match_detections(dets, gts)
    tp = [x for x in m if x["kind"] == "tp"]
    assert len(tp) == 1 and tp[0]["det"]["score"] == 0.9  # highest score claims the box
    assert [x["kind"] for x in m].count("fp") == 1


def test_run_statistics_on_a_store(store):
    iid = store.images.add(np.zeros((240, 320, 3), np.uint8), split="val", source="synthetic")
    names = store.classes.names()
    store.boxes.add(iid, names[0], 10, 10, 60, 60)
    store.boxes.add(iid, names[1], 100, 100, 160, 160)
    model = store.models.add("detector", "context", "mobilenet_v3", names, None)
    run = store.runs.add(model, "detect", name="t")
    store.detections.add(run, iid, [
        {"class_name": names[0], "x1": 11, "y1": 10, "x2": 60, "y2": 61, "score": 0.9},
        {"class_name": names[2], "x1": 200, "y1": 10, "x2": 260, "y2": 60, "score": 0.4},
    ])
    s = run_statistics(store, run, names)
    assert s["per_class"][names[0]]["tp"] == 1
    assert s["per_class"][names[1]]["fn"] == 1
    assert s["per_class"][names[2]]["fp"] == 1
    assert s["confusion"][0, 0] == 1 and s["confusion"][1, len(names)] == 1
    assert s["pr_precision"][0] == 1.0 and abs(s["pr_recall"][-1] - 0.5) < 1e-9
    md = metrics_markdown(s)
    assert names[0] in md and "1.00" in md
