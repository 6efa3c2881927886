"""Box-to-mask assist for Annotate: a mask proposed for a selected box, for the annotator to
accept or edit.

It prefers the active model's own mask (a prediction on this image whose box overlaps the
selected one, IoU >= MIN_IOU, carrying "mask"); without one it runs OpenCV's GrabCut on a crop
around the box, initialised with the box and, when the image has depth, with the depth's
discontinuities: pixels in the box at about the depth of its core are probably the object,
those well in front of or behind it probably background. Pure image code (numpy, OpenCV,
labeling.masks); the editor (app/annotate/masking.py) turns the result into polygon rings.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import cv2
import numpy as np

from labeling.masks import Mask, from_bitmap

MIN_IOU = 0.5  # a prediction's box must overlap the selected box this much to lend its mask
MIN_FILL = 0.02  # a GrabCut result under this share of the box is no proposal
ITERATIONS = 4


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two xyxy boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def best_prediction(box: Sequence[float], predictions: Iterable[dict],
                    min_iou: float = MIN_IOU) -> dict | None:
    """The prediction with a mask whose box overlaps `box` most (at least `min_iou`)."""
    best, found = min_iou, None
    for p in predictions:
        if not p.get("mask"):
            continue
        o = iou(box, (p["x1"], p["y1"], p["x2"], p["y2"]))
        if o >= best:
            best, found = o, p
    return found


def grabcut(rgb: np.ndarray, box: Sequence[float], depth_m: np.ndarray | None = None,
            iterations: int = ITERATIONS) -> np.ndarray | None:
    """A bool (H, W) mask of the object in `box` (xyxy pixels) by GrabCut, or None when it
    finds next to nothing. `depth_m`: metres, NaN where there is no return."""
    h, w = rgb.shape[:2]
    x1, y1 = max(int(np.floor(box[0])), 0), max(int(np.floor(box[1])), 0)
    x2, y2 = min(int(np.ceil(box[2])), w), min(int(np.ceil(box[3])), h)
    if x2 - x1 < 4 or y2 - y1 < 4:
        return None
    mx, my = max(10, (x2 - x1) // 6), max(10, (y2 - y1) // 6)
    cx1, cy1, cx2, cy2 = max(x1 - mx, 0), max(y1 - my, 0), min(x2 + mx, w), min(y2 + my, h)
    crop = np.ascontiguousarray(rgb[cy1:cy2, cx1:cx2, ::-1])  # OpenCV wants BGR
    bx1, by1, bx2, by2 = x1 - cx1, y1 - cy1, x2 - cx1, y2 - cy1
    gc = np.full(crop.shape[:2], cv2.GC_BGD, np.uint8)
    gc[by1:by2, bx1:bx2] = cv2.GC_PR_FGD
    if depth_m is not None and depth_m.shape[:2] == (h, w):
        _depth_hints(gc, depth_m[cy1:cy2, cx1:cx2], (bx1, by1, bx2, by2))
    if not (gc == cv2.GC_BGD).any() and not (gc == cv2.GC_PR_BGD).any():
        gc[[0, -1], :] = cv2.GC_PR_BGD  # the box is the whole picture: its border is a guess
        gc[:, [0, -1]] = cv2.GC_PR_BGD
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.grabCut(crop, gc, (0, 0, 0, 0), bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # too few samples of one side for its colour model
        return None
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
    fg[:, :bx1], fg[:, bx2:], fg[:by1, :], fg[by2:, :] = 0, 0, 0, 0
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    if n < 2:
        return None
    keep = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[keep, cv2.CC_STAT_AREA] < MIN_FILL * (x2 - x1) * (y2 - y1):
        return None
    out = np.zeros((h, w), bool)
    out[cy1:cy2, cx1:cx2] = labels == keep
    return out


def _depth_hints(gc: np.ndarray, depth: np.ndarray, box: tuple[int, int, int, int]) -> None:
    """Mark the box's pixels by depth: near the core's depth -> probably the object (the core
    itself surely, where its depth agrees), far from it -> probably background."""
    bx1, by1, bx2, by2 = box
    d = depth[by1:by2, bx1:bx2]
    bh, bw = d.shape
    core = d[bh // 4:bh - bh // 4, bw // 4:bw - bw // 4]
    if not np.isfinite(core).any():
        return
    ref = float(np.nanmedian(core))
    tol = max(0.15 * ref, 0.3)
    with np.errstate(invalid="ignore"):
        near, far = np.abs(d - ref) <= tol, np.abs(d - ref) > tol
    sub = gc[by1:by2, bx1:bx2]
    sub[far] = cv2.GC_PR_BGD
    sub[near] = cv2.GC_PR_FGD
    inner = np.zeros_like(near)
    inner[bh // 3:bh - bh // 3, bw // 3:bw - bw // 3] = True
    sub[inner & near] = cv2.GC_FGD


def propose(rgb: np.ndarray, box: Sequence[float], depth_m: np.ndarray | None = None,
            predictions: Iterable[dict] = ()) -> tuple[Mask | None, str]:
    """(mask, where it came from) for `box`: a prediction's mask ("model:<id>" or its source)
    when one matches, else GrabCut ("grabcut" or "grabcut+depth"); (None, reason) if neither."""
    p = best_prediction(box, predictions)
    if p is not None:
        return p["mask"], str(p.get("source") or "model")
    bm = grabcut(rgb, box, depth_m)
    how = "grabcut+depth" if depth_m is not None else "grabcut"
    if bm is None:
        return None, how
    return from_bitmap(bm), how
