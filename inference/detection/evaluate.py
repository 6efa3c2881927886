"""Detection metrics, per class and overall, and by occlusion level.

- mAP@0.5 and mAP@[.5:.95]: pycocotools' COCOeval (bbox, all areas, 100 detections/image),
  fed in memory; per-class AP from its precision array; P-R curve = its 101-point interpolated
  precision at IoU 0.5, averaged over classes that have ground truth.
- At one operating point (score >= ``score_thresh``) with greedy same-class matching at
  IoU >= 0.5 (highest score first, each GT matched once): TP, FP, FN, precision TP/(TP+FP),
  recall TP/(TP+FN), F1, accuracy := TP/(TP+FP+FN) (TN is undefined for detection), mean IoU
  of matched pairs, mean score of TPs.
- Confusion matrix (K+1)x(K+1), index 0 = background: class-agnostic greedy matching at IoU >=
  0.5; row = GT class, column = predicted class; an unmatched detection counts in row 0, a
  missed GT in column 0.
- By occlusion level: the same, with the GT of other levels marked crowd/ignored in COCOeval (a
  detection of them is neither TP nor FP) and excluded from the matching counts.
- Mask AP (models with a mask head, GT with masks): COCOeval ``iouType="segm"`` on the RLE
  masks (``mask_map50``, ``mask_map``, per-class ``mask_ap50``, and by occlusion level). A GT
  box without a mask is a crowd region (its box) there: a detection of it is neither TP nor FP.
"""

from __future__ import annotations

import contextlib
import io
import math
import time
from collections.abc import Callable, Sequence, Sized
from typing import Any

import numpy as np
import torch
from pycocotools import mask as cocomask
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from torch.utils.data import DataLoader, Dataset

from inference.detection.data import OCCLUSION_LEVELS, collate
from inference.detection.mask_head import has_mask_head, rle_masks
from labeling.masks import from_bitmap, to_bitmap

IOU_MATCH = 0.5


def _as_np(x: Any, shape: tuple[int, ...] = (-1,), dtype: Any = np.float64) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x if x is not None else [], dtype=dtype).reshape(shape)


def _norm(items: Sequence[dict], with_scores: bool) -> list[dict[str, np.ndarray]]:
    out = []
    for it in items:
        d: dict[str, Any] = {
            "boxes": _as_np(it.get("boxes"), (-1, 4)),
            "labels": _as_np(it.get("labels"), dtype=np.int64),
        }
        for key in ("masks", "size"):  # list of stored mask dicts (None: no mask); (h, w)
            if it.get(key) is not None:
                d[key] = it[key]
        if with_scores:
            d["scores"] = _as_np(it.get("scores"))
        else:
            occ = it.get("occlusion")
            d["occlusion"] = (
                _as_np(occ, dtype=np.int64) if occ is not None else np.full(len(d["labels"]), -1)
            )
        out.append(d)
    return out


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (len(a), len(b)) of xyxy boxes, COCO's convention (no +1)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = (x2 - x1).clip(0) * (y2 - y1).clip(0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def _image_size(g: dict, p: dict) -> tuple[int, int]:
    """(height, width) of an image: recorded, else any mask's, else what holds every box."""
    if g.get("size") is not None:
        return int(g["size"][0]), int(g["size"][1])
    for m in [*g.get("masks", []), *p.get("masks", [])]:
        if m is not None and "rle" in m:
            return int(m["rle"]["size"][0]), int(m["rle"]["size"][1])
    boxes = np.concatenate([g["boxes"], p["boxes"]]).reshape(-1, 4)
    if not len(boxes):
        return 1, 1
    return int(math.ceil(boxes[:, 3].max())) + 1, int(math.ceil(boxes[:, 2].max())) + 1


def _segm(mask: dict | None, box: np.ndarray, height: int, width: int) -> tuple[dict, float]:
    """COCO RLE of a stored mask (or of its box when it has none) and its area."""
    if mask is not None and "rle" in mask:
        rle = {"size": list(mask["rle"]["size"]), "counts": mask["rle"]["counts"].encode("ascii")}
    elif mask is not None:
        rle = from_bitmap(to_bitmap(mask, height, width))["rle"]
        rle = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
    else:
        x1, y1, x2, y2 = (float(v) for v in box)
        rle = cocomask.frPyObjects([[x1, y1, x2, y1, x2, y2, x1, y2]], height, width)[0]
    return rle, float(cocomask.area(rle))


def coco_map(
    gts: Sequence[dict], preds: Sequence[dict], num_classes: int,
    ignore_gt: list[np.ndarray] | None = None, iou_type: str = "bbox",
) -> dict[str, Any]:
    """COCOeval over in-memory GT/predictions; labels 1..num_classes are COCO category ids.
    ``iou_type="segm"`` compares masks (``masks`` of both); a GT without one is a crowd box."""
    segm = iou_type == "segm"
    sizes = [_image_size(g, p) if segm else (1, 1) for g, p in zip(gts, preds, strict=True)]
    images = [{"id": i, "width": w, "height": h} for i, (h, w) in enumerate(sizes)]
    cats = [{"id": c, "name": str(c)} for c in range(1, num_classes + 1)]
    anns: list[dict[str, Any]] = []
    dets: list[dict[str, Any]] = []
    for i, g in enumerate(gts):
        g_masks = g.get("masks") or [None] * len(g["labels"])
        for j, (box, lab) in enumerate(zip(g["boxes"], g["labels"], strict=True)):
            w, h = float(box[2] - box[0]), float(box[3] - box[1])
            crowd = int(ignore_gt is not None and bool(ignore_gt[i][j]))
            ann = {"id": len(anns) + 1, "image_id": i, "category_id": int(lab),
                   "bbox": [float(box[0]), float(box[1]), w, h], "area": w * h, "iscrowd": crowd}
            if segm:
                ann["segmentation"], ann["area"] = _segm(g_masks[j], box, *sizes[i])
                ann["iscrowd"] = int(crowd or g_masks[j] is None)
            anns.append(ann)
    for i, p in enumerate(preds):
        p_masks = p.get("masks") or [None] * len(p["labels"])
        for k, (box, lab, score) in enumerate(zip(p["boxes"], p["labels"], p["scores"],
                                                  strict=True)):
            w, h = float(box[2] - box[0]), float(box[3] - box[1])
            det = {"id": len(dets) + 1, "image_id": i, "category_id": int(lab),
                   "bbox": [float(box[0]), float(box[1]), w, h], "area": w * h, "iscrowd": 0,
                   "score": float(score)}
            if segm:
                det["segmentation"], det["area"] = _segm(p_masks[k], box, *sizes[i])
            dets.append(det)
    has_gt = any(not a["iscrowd"] for a in anns)
    if not has_gt:
        return {"map50": float("nan"), "map": float("nan"), "per_class_ap50": {}, "pr_curve": []}
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = {"images": images, "categories": cats, "annotations": anns}
        coco_gt.createIndex()
        coco_dt = COCO()
        coco_dt.dataset = {"images": images, "categories": cats, "annotations": dets}
        coco_dt.createIndex()
        ev = COCOeval(coco_gt, coco_dt, iouType=iou_type)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    precision = ev.eval["precision"]  # [T, R, K, A, M]
    p50 = precision[0, :, :, 0, -1]  # IoU .5, all areas, 100 dets
    per_class = {}
    for k, cat in enumerate(ev.params.catIds):
        col = p50[:, k]
        if (col > -1).any():
            per_class[int(cat)] = float(col[col > -1].mean())
    valid = (p50 > -1).all(axis=0)
    curve = p50[:, valid].mean(axis=1) if valid.any() else np.zeros(p50.shape[0])
    recalls = ev.params.recThrs
    return {
        "map": float(max(ev.stats[0], 0.0)),
        "map50": float(max(ev.stats[1], 0.0)),
        "per_class_ap50": per_class,
        "pr_curve": [[float(r), float(p)] for r, p in zip(recalls, curve, strict=True)],
    }


def _greedy(iou: np.ndarray, order: np.ndarray) -> list[tuple[int, int]]:
    """Match predictions (in ``order``) to the best unmatched GT with IoU >= 0.5."""
    taken = np.zeros(iou.shape[1], dtype=bool)
    pairs = []
    for p in order:
        if iou.shape[1] == 0:
            break
        cand = np.where(taken, -1.0, iou[p])
        g = int(cand.argmax())
        if cand[g] >= IOU_MATCH:
            taken[g] = True
            pairs.append((int(p), g))
    return pairs


def match_counts(
    gts: Sequence[dict], preds: Sequence[dict], num_classes: int, score_thresh: float,
    gt_mask: list[np.ndarray] | None = None,
) -> dict[str, Any]:
    """Per-class TP/FP/FN, matched IoUs and TP scores, plus the confusion matrix."""
    k1 = num_classes + 1
    tp = np.zeros(k1, dtype=np.int64)
    fp = np.zeros(k1, dtype=np.int64)
    fn = np.zeros(k1, dtype=np.int64)
    ious: list[list[float]] = [[] for _ in range(k1)]
    tp_scores: list[list[float]] = [[] for _ in range(k1)]
    confusion = np.zeros((k1, k1), dtype=np.int64)
    for i, (g, p) in enumerate(zip(gts, preds, strict=True)):
        keep = p["scores"] >= score_thresh
        pb, pl, ps = p["boxes"][keep], p["labels"][keep], p["scores"][keep]
        counted = gt_mask[i] if gt_mask is not None else np.ones(len(g["labels"]), dtype=bool)
        iou_all = box_iou(pb, g["boxes"])
        for c in range(1, k1):
            pi = np.flatnonzero(pl == c)
            gi = np.flatnonzero(g["labels"] == c)
            iou = iou_all[np.ix_(pi, gi)]
            order = np.argsort(-ps[pi], kind="stable")
            pairs = _greedy(iou, order)
            matched_p = {a for a, _ in pairs}
            matched_g = {b for _, b in pairs}
            for a, b in pairs:
                if counted[gi[b]]:
                    tp[c] += 1
                    ious[c].append(float(iou[a, b]))
                    tp_scores[c].append(float(ps[pi[a]]))
            # A detection matched to an uncounted (other-level) GT is neither TP nor FP.
            unmatched_p = [a for a in range(len(pi)) if a not in matched_p]
            if gt_mask is not None and len(gi):
                unmatched_p = [
                    a for a in unmatched_p
                    if not (iou[a].size and (iou[a][~counted[gi]] >= IOU_MATCH).any())
                ]
            fp[c] += len(unmatched_p)
            fn[c] += sum(1 for b in range(len(gi)) if b not in matched_g and counted[gi[b]])
        # Confusion: class-agnostic matching.
        pairs = _greedy(iou_all, np.argsort(-ps, kind="stable"))
        mp = {a for a, _ in pairs}
        mg = {b for _, b in pairs}
        for a, b in pairs:
            if counted[b]:
                confusion[int(g["labels"][b]), int(pl[a])] += 1
        for a in range(len(pl)):
            if a not in mp:
                confusion[0, int(pl[a])] += 1
        for b in range(len(g["labels"])):
            if b not in mg and counted[b]:
                confusion[int(g["labels"][b]), 0] += 1
    return {"tp": tp, "fp": fp, "fn": fn, "ious": ious, "tp_scores": tp_scores,
            "confusion": confusion}


def _ratios(tp: int, fp: int, fn: int, ious: list[float], scores: list[float]) -> dict[str, Any]:
    def div(a: float, b: float) -> float:
        return float(a / b) if b else 0.0

    precision, recall = div(tp, tp + fp), div(tp, tp + fn)
    return {
        "tp": int(tp), "fp": int(fp), "fn": int(fn),
        "precision": precision, "recall": recall,
        "f1": div(2 * precision * recall, precision + recall),
        "accuracy": div(tp, tp + fp + fn),
        "mean_iou": float(np.mean(ious)) if ious else 0.0,
        "mean_tp_score": float(np.mean(scores)) if scores else 0.0,
    }


def compute_metrics(
    gts: Sequence[dict], preds: Sequence[dict], class_names: Sequence[str], *,
    score_thresh: float = 0.5, by_occlusion: bool = True,
) -> dict[str, Any]:
    """All metrics for matched lists of GT and prediction dicts (torchvision format)."""
    if len(gts) != len(preds):
        raise ValueError(f"{len(gts)} ground-truth images but {len(preds)} prediction sets")
    g, p = _norm(gts, False), _norm(preds, True)
    k = len(class_names)
    with_masks = any("masks" in x for x in p) and \
        any(m is not None for x in g for m in x.get("masks", []))
    out = _summary(g, p, class_names, score_thresh, None, with_masks)
    out["confusion_labels"] = ["background", *class_names]
    if by_occlusion:
        out["by_occlusion"] = {}
        for code, level in enumerate(OCCLUSION_LEVELS):
            mask = [x["occlusion"] == code for x in g]
            if not any(m.any() for m in mask):
                continue
            s = _summary(g, p, class_names, score_thresh, mask, with_masks)
            out["by_occlusion"][level] = {
                key: s[key] for key in ("map50", "map", "precision", "recall", "f1", "accuracy",
                                        "mean_iou", "mean_tp_score", "tp", "fp", "fn", "num_gt",
                                        "mask_map50", "mask_map") if key in s
            }
    out["num_images"] = len(g)
    out["num_classes"] = k
    return out


def _summary(g: list, p: list, class_names: Sequence[str], score_thresh: float,
             mask: list[np.ndarray] | None, with_masks: bool = False) -> dict[str, Any]:
    k = len(class_names)
    ignore = [~m for m in mask] if mask is not None else None
    coco = coco_map(g, p, k, ignore)
    segm = coco_map(g, p, k, ignore, iou_type="segm") if with_masks else None
    m = match_counts(g, p, k, score_thresh, mask)
    per_class = {}
    for c in range(1, k + 1):
        r = _ratios(m["tp"][c], m["fp"][c], m["fn"][c], m["ious"][c], m["tp_scores"][c])
        r["ap50"] = coco["per_class_ap50"].get(c)
        r["num_gt"] = int(r["tp"] + r["fn"])
        if segm is not None:
            r["mask_ap50"] = segm["per_class_ap50"].get(c)
        per_class[class_names[c - 1]] = r
    overall = _ratios(
        m["tp"].sum(), m["fp"].sum(), m["fn"].sum(),
        [x for c in m["ious"] for x in c], [x for c in m["tp_scores"] for x in c],
    )
    masks = {} if segm is None else {"mask_map50": segm["map50"], "mask_map": segm["map"]}
    return {
        **overall,
        **masks,
        "num_gt": int(overall["tp"] + overall["fn"]),
        "map50": coco["map50"], "map": coco["map"],
        "pr_curve": coco["pr_curve"],
        "per_class": per_class,
        "confusion": m["confusion"].tolist(),
        "score_thresh": score_thresh,
    }


def _gt_masks(target: dict[str, torch.Tensor]) -> list[dict | None]:
    has = target.get("has_mask")
    bitmaps = target["masks"].numpy().astype(bool)
    return [from_bitmap(b) if has is None or bool(has[i]) else None
            for i, b in enumerate(bitmaps)]


@torch.inference_mode()
def predict(
    model: torch.nn.Module, dataset: Dataset, *, batch_size: int = 2,
    progress: Callable[[int, int], None] | None = None, masks: bool | None = None,
) -> tuple[list[dict], list[dict], float]:
    """Run the model over a dataset -> (gts, preds, images/s). With ``masks`` (default: when
    the model has a mask head) predictions and GT carry ``masks`` as stored RLE dicts (turned
    into RLE per batch: a full-size probability map per detection would not fit in memory)."""
    want = has_mask_head(model) if masks is None else masks
    model.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate)
    total = len(dataset) if isinstance(dataset, Sized) else 0
    gts: list[dict[str, Any]] = []
    preds: list[dict[str, Any]] = []
    seconds = 0.0
    device = next(model.parameters()).device
    for images, targets in loader:
        start = time.perf_counter()
        out = model([im.to(device) for im in images])
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        seconds += time.perf_counter() - start
        for im, t, o in zip(images, targets, out, strict=True):
            gt = {"boxes": t["boxes"], "labels": t["labels"], "occlusion": t["occlusion"],
                  "size": tuple(im.shape[-2:])}
            pred: dict[str, Any] = {k: v.cpu() for k, v in o.items() if k != "masks"}
            if want and "masks" in t:
                gt["masks"] = _gt_masks(t)
            if want and "masks" in o:
                pred["masks"] = rle_masks(o["masks"])
            gts.append(gt)
            preds.append(pred)
        if progress is not None:
            progress(len(gts), total)
    return gts, preds, (len(gts) / seconds if seconds > 0 else 0.0)


def evaluate_model(
    model: torch.nn.Module, dataset: Dataset, class_names: Sequence[str], *,
    score_thresh: float = 0.5, batch_size: int = 2,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    gts, preds, ips = predict(model, dataset, batch_size=batch_size, progress=progress)
    metrics = compute_metrics(gts, preds, class_names, score_thresh=score_thresh)
    metrics["images_per_s"] = ips
    return metrics


def _f4(v: Any) -> str:
    return "-" if v is None else f"{float(v):.4f}"


def format_table(metrics: dict[str, Any]) -> str:
    """A readable per-class table plus the overall and occlusion rows."""
    head = f"{'class':<22}{'P':>7}{'R':>7}{'F1':>7}{'Acc':>7}{'IoU':>7}{'conf':>7}{'AP50':>7}{'nGT':>6}"
    lines = [head]
    for name, r in metrics["per_class"].items():
        ap = "-" if r["ap50"] is None else f"{r['ap50']:.3f}"
        lines.append(
            f"{name:<22}{r['precision']:>7.3f}{r['recall']:>7.3f}{r['f1']:>7.3f}"
            f"{r['accuracy']:>7.3f}{r['mean_iou']:>7.3f}{r['mean_tp_score']:>7.3f}{ap:>7}"
            f"{r['num_gt']:>6}"
        )
    lines.append(
        f"{'overall':<22}{metrics['precision']:>7.3f}{metrics['recall']:>7.3f}"
        f"{metrics['f1']:>7.3f}{metrics['accuracy']:>7.3f}{metrics['mean_iou']:>7.3f}"
        f"{metrics['mean_tp_score']:>7.3f}{metrics['map50']:>7.3f}{metrics['num_gt']:>6}"
    )
    lines.append(f"mAP@0.5 {metrics['map50']:.4f}   mAP@[.5:.95] {metrics['map']:.4f}"
                 + (f"   images/s {metrics['images_per_s']:.2f}" if "images_per_s" in metrics else ""))
    if "mask_map50" in metrics:
        lines.append(f"mask mAP@0.5 {_f4(metrics['mask_map50'])}   mask mAP@[.5:.95]"
                     f" {_f4(metrics['mask_map'])}")
    for level, r in metrics.get("by_occlusion", {}).items():
        lines.append(
            f"occlusion {level:<8} mAP@0.5 {r['map50']:.4f}  recall {r['recall']:.3f}"
            f"  F1 {r['f1']:.3f}  nGT {r['num_gt']}"
            + (f"  mask mAP@0.5 {_f4(r['mask_map50'])}" if "mask_map50" in r else "")
        )
    return "\n".join(lines)
