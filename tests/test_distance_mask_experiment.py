"""The box-versus-mask distance comparison (app/experiments/distance_masks.py) on a few
generated frames, and the distance job reading a detection's stored mask.

The `mask_predicted` row is exercised with a STAND-IN mask source, not a detector: the true
visible masks of the re-render, degraded (eroded, dilated or shifted by a few pixels, one in
four dropped), with boxes jittered, so the matching by IoU, the unmatched fallback and the
scoring run as they will with a real mask head's predictions. Its figures say nothing about
a real model's masks."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.experiments.distance import ScoredFrame
from app.experiments.distance_masks import (
    VARIANTS,
    box_iou,
    collect_mask_records,
    match_masks,
    summarise_masks,
    true_masks,
)
from app.jobs.kinds.perception import distance_settings_from, run_distance
from inference.depth import from_metres
from labeling.masks import from_bitmap
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth


def degraded_source(sf: ScoredFrame) -> list[dict]:
    """Stand-in for a mask head: each object's true mask eroded, dilated or shifted by 2 px in
    turn, every fourth object left out (a missed detection), boxes shifted by 1 px."""
    out = []
    k = np.ones((5, 5), np.uint8)
    for i, (o, m) in enumerate(zip(sf.objects, true_masks(sf.frame, sf.objects), strict=True)):
        if i % 4 == 3:
            continue
        kind = i % 3
        if kind == 0:
            d = cv2.erode(m.astype(np.uint8), k).astype(bool)
            d = d if d.any() else m
        elif kind == 1:
            d = cv2.dilate(m.astype(np.uint8), k).astype(bool)
        else:
            d = np.roll(m, 2, axis=1)
        x1, y1, x2, y2 = o["box"]
        out.append({"box": [x1 + 1, y1, x2 + 2, y2 + 1], "mask": from_bitmap(d) if i % 2 else d})
    return out


def test_match_masks_is_one_to_one_at_iou_half() -> None:
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [50, 50, 60, 60]], float)
    preds = [{"box": [21, 0, 31, 10], "mask": "b"}, {"box": [0, 0, 10, 11], "mask": "a"},
             {"box": [1, 0, 11, 10], "mask": "a2"}, {"box": [55, 55, 65, 65], "mask": "c"}]
    assert box_iou(gt[:1], gt[:1])[0, 0] == pytest.approx(1.0)
    assert match_masks(gt, preds) == ["a", "b", None]  # the best of two for the first; c < 0.5


def test_mask_comparison_rows_with_a_stand_in_mask_source(store) -> None:
    from maps.sim.dataset import generate_dataset

    generate_dataset(store, 4, seed=3)
    s = distance_settings_from({})
    recs, skipped, mismatched = collect_mask_records(store, s, degraded_source)
    assert recs and mismatched == 0
    out = summarise_masks(recs, skipped, mismatched)
    json.dumps(out)  # the JSON line
    for v in VARIANTS:
        assert out[v]["n"] == len(recs) and out[v]["mse_m2"] is not None
        assert 0 <= out[v]["within_0_1_share"] <= 1
    assert 0 < out["mask_predicted"]["matched"] < len(recs)  # every fourth object left out
    assert set(out["by_occlusion"]) <= {"low", "medium", "high"}
    for cls, row in out["by_class"].items():
        assert row["box"]["n"] == sum(r["class"] == cls for r in recs)
    # these few frames are easy ones: the true masks read them within a few centimetres
    assert out["mask_true"]["mse_m2"] < 0.05
    # without a source the predicted row is null and says why
    bare = summarise_masks([{k: v for k, v in r.items() if k != "mask_predicted"} for r in recs], 0, 0,
                           "no --model given")
    assert bare["mask_predicted"] is None and bare["mask_predicted_reason"] == "no --model given"


def test_distance_job_reads_a_detections_mask(store) -> None:
    wall = Panel(x=4.15, y0=-0.6, y1=0.6, top=1.6)
    pole = Panel(x=1.65, y0=-0.3, y1=0.1, top=1.8)
    depth = render_depth(INTR, MOUNT, [wall, pole])
    near_pole = render_depth(INTR, MOUNT, [pole])
    mask = np.isfinite(depth) & (np.abs(depth - render_depth(INTR, MOUNT, [wall])) < 1e-6) & ~(
        np.abs(depth - near_pole) < 1e-6)
    iid = store.images.add(np.full((480, 640, 3), 128, np.uint8), split="test", source="synthetic",
                           depth=from_metres(depth), intrinsics=INTR, meta={"camera_mount": MOUNT.to_dict()})
    run = store.runs.add(None, "detect")
    b = panel_box(INTR, MOUNT, wall)
    row = {"class_name": "elevator", "x1": b[0], "y1": max(b[1], 0), "x2": b[2], "y2": b[3], "score": 0.9}
    store.detections.add(run, iid, [{**row, "mask": from_bitmap(mask)}, dict(row)])  # the second without
    res = run_distance(store, run)
    assert res["masked"] == 1
    d_mask, d_box = sorted(store.detections.of_run(run), key=lambda d: d["id"])
    assert d_mask["distance_method"] == "depth" and d_mask["distance_m"] == pytest.approx(4.0, abs=0.03)
    # (the box estimator sets the pole aside here too: it continues below the box)
    assert d_box["distance_method"] == "depth" and d_box["distance_m"] == pytest.approx(4.0, abs=0.05)
    res_off = run_distance(store, run, {"use_masks": False})
    assert res_off["masked"] == 0
