"""Metrics: mAP agrees with a direct pycocotools COCOeval; P/R/F1/IoU/confusion by hand."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from inference.detection.evaluate import compute_metrics


def _random_set(seed: int, n_images: int = 12, k: int = 4):
    rng = np.random.default_rng(seed)
    gts, preds = [], []
    for i in range(n_images):
        ng = 0 if i % 5 == 0 else int(rng.integers(1, 5))  # some empty images
        xy = rng.uniform(0, 200, (ng, 2))
        wh = rng.uniform(10, 80, (ng, 2))
        gb = np.concatenate([xy, xy + wh], 1)
        gl = rng.integers(1, k, ng)  # class k never appears in GT: an absent class
        gts.append({"boxes": gb, "labels": gl, "occlusion": rng.integers(0, 3, ng)})
        # detections: jittered copies of GT (some relabelled) plus random false positives
        jitter = gb + rng.normal(0, 6, gb.shape)
        dl = np.where(rng.random(ng) < 0.8, gl, rng.integers(1, k + 1, ng))
        nf = int(rng.integers(0, 4)) if i % 7 else 0
        fxy = rng.uniform(0, 200, (nf, 2))
        fb = np.concatenate([fxy, fxy + rng.uniform(10, 60, (nf, 2))], 1)
        boxes = np.concatenate([jitter, fb]) if ng + nf else np.zeros((0, 4))
        boxes[:, 2:] = np.maximum(boxes[:, 2:], boxes[:, :2] + 1)
        labels = np.concatenate([dl, rng.integers(1, k + 1, nf)]).astype(int)
        preds.append({"boxes": boxes, "labels": labels, "scores": rng.random(ng + nf)})
    return gts, preds, [f"c{j}" for j in range(1, k + 1)]


def _direct_cocoeval(gts, preds, k):
    """Written out the way pycocotools' own docs do it: a GT json + loadRes of the results."""
    gt = {"images": [{"id": i + 1} for i in range(len(gts))],
          "categories": [{"id": c} for c in range(1, k + 1)], "annotations": []}
    for i, g in enumerate(gts):
        for b, lab in zip(g["boxes"], g["labels"], strict=True):
            w, h = b[2] - b[0], b[3] - b[1]
            gt["annotations"].append({"id": len(gt["annotations"]) + 1, "image_id": i + 1,
                                      "category_id": int(lab), "bbox": [b[0], b[1], w, h],
                                      "area": w * h, "iscrowd": 0})
    res = [{"image_id": i + 1, "category_id": int(lab), "score": float(s),
            "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]]}
           for i, p in enumerate(preds) for b, lab, s in zip(p["boxes"], p["labels"], p["scores"], strict=True)]
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = gt
        coco.createIndex()
        dt = coco.loadRes(res)
        ev = COCOeval(coco, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev.stats[1], ev.stats[0]


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_map_equals_direct_cocoeval(seed: int) -> None:
    gts, preds, names = _random_set(seed)
    m = compute_metrics(gts, preds, names)
    map50, mapall = _direct_cocoeval(gts, preds, len(names))
    assert abs(m["map50"] - map50) < 1e-4
    assert abs(m["map"] - mapall) < 1e-4
    assert 0 < m["map50"] < 1
    assert m["per_class"]["c4"]["ap50"] is None  # absent from GT
    assert m["per_class"]["c4"]["num_gt"] == 0
    assert len(m["pr_curve"]) == 101
    assert set(m["by_occlusion"]) <= {"low", "medium", "high"}


def test_perfect_detections_score_one() -> None:
    gts, _, names = _random_set(9)
    preds = [{"boxes": g["boxes"], "labels": g["labels"], "scores": np.ones(len(g["labels"]))}
             for g in gts]
    m = compute_metrics(gts, preds, names)
    assert m["map50"] == pytest.approx(1.0) and m["map"] == pytest.approx(1.0)
    assert m["precision"] == m["recall"] == m["f1"] == m["accuracy"] == 1.0
    assert m["mean_iou"] == pytest.approx(1.0)
    for level in m["by_occlusion"].values():
        assert level["map50"] == pytest.approx(1.0) and level["recall"] == 1.0


def test_hand_computed_small_case() -> None:
    names = ["stairs", "door"]
    gts = [
        {"boxes": [[0, 0, 10, 10], [20, 20, 40, 40]], "labels": [1, 2], "occlusion": [0, 2]},
        {"boxes": [[0, 0, 10, 10]], "labels": [2], "occlusion": [1]},
        {"boxes": np.zeros((0, 4)), "labels": [], "occlusion": []},
    ]
    preds = [
        # TP stairs IoU = 50/100... box [0,0,10,5] vs [0,0,10,10]: IoU 0.5 -> match
        {"boxes": [[0, 0, 10, 5], [20, 20, 40, 40], [50, 50, 60, 60]],
         "labels": [1, 1, 2], "scores": [0.9, 0.8, 0.7]},
        {"boxes": [[0, 0, 10, 10]], "labels": [2], "scores": [0.3]},  # below score threshold
        {"boxes": [[1, 1, 5, 5]], "labels": [1], "scores": [0.95]},  # FP on an empty image
    ]
    m = compute_metrics(gts, preds, names, score_thresh=0.5)
    st, door = m["per_class"]["stairs"], m["per_class"]["door"]
    # stairs: TP (IoU .5), FP (door GT labelled stairs), FP (empty image)
    assert (st["tp"], st["fp"], st["fn"]) == (1, 2, 0)
    assert st["precision"] == pytest.approx(1 / 3) and st["recall"] == 1.0
    assert st["f1"] == pytest.approx(0.5) and st["accuracy"] == pytest.approx(1 / 3)
    assert st["mean_iou"] == pytest.approx(0.5) and st["mean_tp_score"] == pytest.approx(0.9)
    # door: FP [50..60], both door GT missed (one by the threshold)
    assert (door["tp"], door["fp"], door["fn"]) == (0, 1, 2)
    assert m["tp"] == 1 and m["fp"] == 3 and m["fn"] == 2
    assert m["accuracy"] == pytest.approx(1 / 6)
    assert m["confusion_labels"] == ["background", "stairs", "door"]
    cm = np.array(m["confusion"])
    assert cm[1, 1] == 1  # stairs found as stairs
    assert cm[2, 1] == 1  # door GT detected as stairs (class confusion)
    assert cm[2, 0] == 1  # door GT in image 2 missed
    assert cm[0, 2] == 1 and cm[0, 1] == 1  # background detected as door / stairs
    assert cm.sum() == 5
    # occlusion: "high" has only the door GT in image 0, found as the wrong class -> recall 0
    high = m["by_occlusion"]["high"]
    assert high["num_gt"] == 1 and high["recall"] == 0.0
    low = m["by_occlusion"]["low"]
    assert low["num_gt"] == 1 and low["recall"] == 1.0


def test_length_mismatch_is_refused() -> None:
    with pytest.raises(ValueError, match="2 ground-truth images but 1"):
        compute_metrics([{"boxes": [], "labels": []}] * 2, [{"boxes": [], "labels": [],
                                                              "scores": []}], ["a"])
