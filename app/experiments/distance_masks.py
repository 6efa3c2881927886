"""The box-versus-mask distance comparison: every ground-truth box of the stored synthetic
frames read three ways by `estimate_distances`, scored against the simulated scene as the
distance experiment scores it (app/experiments/distance.py: the nearest visible point of
the re-rendered frame, the squared map-position error):

- "box": the box alone (the estimator without masks, what the distance experiment reports);
- "mask_true": the box with its object's true visible pixels as its mask (the re-render's
  per-pixel ids: the front-most instance, which is the pane for glass, or the surface the
  depth camera measured), the ceiling of what a perfect mask head gives this estimator;
- "mask_predicted": the box with the mask of the predicted detection matching it (IoU >= 0.5,
  the best), from a `MaskSource` (a detector with a mask head: `model_mask_source`); a box
  no prediction matches is read without a mask (as the deployed job reads a box without one)
  and counted apart. Without a source the row is None and `summarise_masks` says why.

The headline per variant is the MSE over boxes with a distance and the share of boxes whose
squared error is at most 0.1 m^2 (Macias-Garcia et al.'s correct position), beside the
no-distance count, overall, per occlusion level and per class.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from app.experiments.distance import STEREO_CORRECT_M2, ScoredFrame, range_bin, scored_frames
from app.experiments.distance_truth import object_truth
from inference.distance import DistanceSettings

VARIANTS: tuple[str, ...] = ("box", "mask_predicted", "mask_true")
MATCH_IOU = 0.5

# one frame -> its predicted detections, each {"box": xyxy, "mask": bitmap or stored mask dict}
MaskSource = Callable[[ScoredFrame], list[dict]]


def true_masks(frame: Any, objs: list[dict]) -> list[np.ndarray]:
    """Each object's visible pixels in the re-render: where it is the front-most instance (a
    glass pane included) or the surface the depth camera measured (an object seen through
    glass), the pixels its generator label counts."""
    return [(frame.instances == int(o["id"])) | (frame.surface_ids == int(o["id"])) for o in objs]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in `a` (N, 4) with every box in `b` (M, 4), xyxy: (N, M)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def match_masks(gt_boxes: np.ndarray, preds: list[dict], min_iou: float = MATCH_IOU) -> list[Any]:
    """Each ground-truth box's predicted mask: greedy one-to-one matching by IoU (highest
    first) at IoU >= min_iou; None where no prediction matches."""
    out: list[Any] = [None] * len(gt_boxes)
    if not preds or not len(gt_boxes):
        return out
    iou = box_iou(gt_boxes, np.array([p["box"] for p in preds], float))
    pairs = sorted(((iou[i, j], i, j) for i, j in zip(*np.nonzero(iou >= min_iou), strict=True)), reverse=True)
    used_g: set[int] = set()
    used_p: set[int] = set()
    for _, i, j in pairs:
        if i in used_g or j in used_p:
            continue
        used_g.add(int(i))
        used_p.add(int(j))
        out[int(i)] = preds[int(j)].get("mask")
    return out


def collect_mask_records(store: Any, settings: DistanceSettings, source: MaskSource | None = None,
                         progress: Callable[[float, str], None] | None = None) -> tuple[list[dict], int, int]:
    """One record per scored box: image, object id, class, occlusion level, true range, and
    per variant its method and squared map-position error (None without a distance; the
    predicted variant only with `source`, plus whether a prediction matched). Also the
    objects with nothing measurable and the frames that did not re-render to their labels."""
    from inference.distance import estimate_distances, range_factor

    recs: list[dict] = []
    skipped = mismatched = 0
    for sf in scored_frames(store, progress):
        if sf.frame is None:
            mismatched += 1
            continue
        frame, objs, boxes = sf.frame, sf.objects, sf.boxes
        assert boxes is not None and sf.depth is not None
        classes = [o["class"] for o in objs]
        masks: dict[str, list[Any] | None] = {"box": None, "mask_true": list(true_masks(frame, objs))}
        if source is not None:
            masks["mask_predicted"] = match_masks(boxes, source(sf))
        est = {k: estimate_distances(boxes, classes, sf.depth, sf.intr, sf.mount, settings, masks=m)
               for k, m in masks.items()}
        xy = {k: sf.pose.base_to_map(r.point_base)[:, :2] for k, r in est.items()}
        rfac = range_factor(sf.intr, sf.mount)
        for j, o in enumerate(objs):
            gt = object_truth(frame, sf.world, int(o["id"]), sf.pose, rfac)
            if gt is None:
                skipped += 1
                continue
            rec: dict[str, Any] = {"image": sf.image_id, "id": int(o["id"]), "class": o["class"],
                                   "level": o.get("level", "?"), "true_m": gt[1]}
            for k, r in est.items():
                ok = r.method[j] != "none"
                rec[k] = {"method": str(r.method[j]),
                          "sq_m2": float(np.sum((xy[k][j] - gt[0]) ** 2)) if ok else None,
                          "err_m": float(r.distance_m[j] - gt[1]) if ok else None}
            if source is not None:
                pm = masks["mask_predicted"]
                rec["mask_predicted"]["matched"] = pm is not None and pm[j] is not None
            recs.append(rec)
    return recs, skipped, mismatched


def variant_stats(recs: Iterable[dict], key: str) -> dict | None:
    """mse_m2 (over the boxes with a distance), within_0_1_share (boxes with a distance whose
    squared error is <= 0.1 m^2, of all boxes with a distance), n, no_distance,
    floor_plane, median |range error| for variant `key`; None where no record has it."""
    rs = [r[key] for r in recs if r.get(key) is not None]
    if not rs:
        return None
    got = [r for r in rs if r["sq_m2"] is not None]
    sq = np.array([r["sq_m2"] for r in got])
    out = {"n": len(rs), "no_distance": len(rs) - len(got),
           "floor_plane": sum(r["method"] == "floor_plane" for r in rs),
           "mse_m2": float(sq.mean()) if len(sq) else None,
           "within_0_1_share": float(np.mean(sq <= STEREO_CORRECT_M2)) if len(sq) else None,
           "median_abs_err_m": float(np.median(np.abs([r["err_m"] for r in got]))) if got else None}
    if any("matched" in r for r in rs):
        out["matched"] = sum(bool(r.get("matched")) for r in rs)
    return out


def summarise_masks(recs: list[dict], skipped: int, mismatched: int,
                    predicted_reason: str | None = None) -> dict:
    """The comparison's figures: per variant overall (None for "mask_predicted" without a
    mask source, with `predicted_reason`), by occlusion level, by class and by true range, and
    the ten worst true-mask readings (what the remaining error is made of)."""
    out: dict[str, Any] = {k: variant_stats(recs, k) for k in VARIANTS}
    if out["mask_predicted"] is None:
        out["mask_predicted_reason"] = predicted_reason or "no mask source given"
    for name, key in (("by_occlusion", lambda r: str(r["level"])), ("by_class", lambda r: str(r["class"])),
                      ("by_range", lambda r: range_bin(r["true_m"]))):
        groups: dict[str, list[dict]] = {}
        for r in recs:
            groups.setdefault(key(r), []).append(r)
        out[name] = {g: {k: variant_stats(rs, k) for k in VARIANTS} for g, rs in sorted(groups.items())}
    worst = sorted((r for r in recs if r["mask_true"]["sq_m2"] is not None), key=lambda r: -r["mask_true"]["sq_m2"])
    out["worst_mask_true"] = [
        {"seed": r.get("seed"), "image": r["image"], "class": r["class"], "level": r["level"],
         "true_m": round(r["true_m"], 3), "method": r["mask_true"]["method"],
         "err_m": round(r["mask_true"]["err_m"], 3), "sq_m2": round(r["mask_true"]["sq_m2"], 4),
         "box_sq_m2": None if r["box"]["sq_m2"] is None else round(r["box"]["sq_m2"], 4)}
        for r in worst[:10]]
    out["boxes"], out["skipped"], out["not_reproducible"] = len(recs), skipped, mismatched
    return out


def model_mask_source(store: Any, ref: int | str, score_thresh: float = 0.5) -> MaskSource:
    """Predicted detections with masks from a detector with a mask head (a model id or a
    checkpoint path, as `hazardnav detect --model`): each output's "masks" (torchvision's
    (K, 1, H, W) probabilities, > 0.5) or per-detection "mask" (a stored mask dict), kept
    above `score_thresh`. Raises ValueError when the model gives no masks."""
    import torch

    from inference.detection.data import to_tensor
    from inference.detection.service import load_model

    model, _classes = load_model(store, int(ref) if str(ref).isdigit() else ref)

    def source(sf: ScoredFrame) -> list[dict]:
        with torch.inference_mode():
            out = model([to_tensor(store.images.load_rgb(sf.image_id))])[0]
        keep = [i for i, s in enumerate(out["scores"].tolist()) if s >= score_thresh]
        boxes = out["boxes"].cpu().numpy()
        if "masks" in out:
            bm = (out["masks"][:, 0] > 0.5).cpu().numpy()
            return [{"box": boxes[i].tolist(), "mask": bm[i]} for i in keep]
        if "mask" in out:
            return [{"box": boxes[i].tolist(), "mask": out["mask"][i]} for i in keep]
        raise ValueError(f"model {ref} gives no masks (build it with a mask head: build_detector(..., masks=True))")

    return source
