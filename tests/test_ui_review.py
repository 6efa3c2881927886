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


def _ranked_store(store):
    """Image 1 clean (one TP), image 2 two FPs and a miss of a heavily occluded box, image 3 a
    wrong class and a loosely placed TP (low IoU)."""
    names = store.classes.names()
    ids = [store.images.add(np.full((240, 320, 3), 40 * k, np.uint8), split="val",
                            source="synthetic") for k in range(3)]
    store.boxes.add(ids[0], names[0], 10, 10, 60, 60, occlusion="low")
    store.boxes.add(ids[1], names[1], 100, 100, 160, 160, occlusion="high")
    store.boxes.add(ids[2], names[0], 10, 10, 60, 60, occlusion="low")
    store.boxes.add(ids[2], names[1], 100, 100, 200, 200, occlusion="medium")
    model = store.models.add("detector", "context", "mobilenet_v3", names, None)
    run = store.runs.add(model, "detect", name="ranked")
    store.detections.add(run, ids[0], [_box(names[0], 10, 10, 60, 61, 0.9)])
    store.detections.add(run, ids[1], [_box(names[2], 200, 10, 260, 60, 0.8),
                                       _box(names[2], 10, 150, 60, 200, 0.4)])
    store.detections.add(run, ids[2], [_box(names[2], 11, 10, 60, 60, 0.7),
                                       _box(names[1], 100, 100, 180, 180, 0.6)])  # IoU 0.64
    return ids, run


def test_low_iou_is_a_tp_and_an_error():
    m = match_detections([_box("person", 0, 0, 80, 80, 0.9)], [_box("person", 0, 0, 100, 100)])
    assert m[0]["kind"] == "tp" and m[0]["low_iou"] and abs(m[0]["iou"] - 0.64) < 1e-9


def test_images_ranked_by_errors_and_filtered(store):
    from app.ui.review_stats import rank_by_errors, ranking_markdown

    ids, run = _ranked_store(store)
    rows = rank_by_errors(store, run)
    assert [r["image_id"] for r in rows] == [ids[1], ids[2], ids[0]]
    assert [r["errors"] for r in rows] == [3, 2, 0]
    assert (rows[0]["fp"], rows[0]["fn"]) == (2, 1)
    assert (rows[1]["wrong_class"], rows[1]["low_iou"], rows[1]["tp"]) == (1, 1, 1)
    only = lambda **f: [r["image_id"] for r in rank_by_errors(store, run, **f)]  # noqa: E731
    assert only(error="low_iou") == [ids[2]]
    assert only(error="fn") == [ids[1]]
    assert only(error="errors") == [ids[1], ids[2]]
    assert only(occlusion="high") == [ids[1]]
    names = store.classes.names()
    assert only(class_name=names[0]) == [ids[2], ids[0]]  # wrong class on a names[0] truth
    assert only(score=(0.5, 1.0), error="fp") == [ids[1]]
    assert only(order="image id") == ids
    md = ranking_markdown(rows, current=ids[2])
    assert f"| 2 | **{ids[2]}** | 2 | 0 | 0 | 1 | 1 |" in md
