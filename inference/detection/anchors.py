"""Anchors fitted to the training boxes (autoanchor), so tall thin hazards get tall anchors.

Why: a detector whose anchors are square-ish and small never proposes the typical hazard box
(doors, glass doors, people, escalator sides: 3-4 times taller than wide, half the image
high), so its RPN starts from boxes that hardly overlap the targets. As Ultralytics'
autoanchor does, the boxes are taken at the training scale (the detector's own resize to
``min_size`` / ``max_size``) and clustered: k-means on log aspect ratio (h / w) gives the
shapes, k-means on log sqrt(area) gives one size per FPN level (smallest on the finest
level). torchvision's AnchorGenerator uses every shape at every level, so shapes and sizes are
fitted separately. With too few boxes the defaults are kept. ``anchor_fit`` reports the best
possible recall (share of boxes with a same-centre anchor of IoU >= 0.5) of both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MIN_BOXES = 20
RATIO_RANGE = (1 / 8, 8.0)
MIN_RATIO_STEP = 1.5  # neighbouring shapes at least this factor apart (no redundant anchors)
BPR_IOU = 0.5


@dataclass(frozen=True)
class AnchorFit:
    """Fitted anchors (JSON-safe) and how well each set covers the boxes."""

    sizes: list[int]
    ratios: list[float]
    boxes: int
    fitted: bool
    bpr: float
    default_bpr: float
    mean_iou: float
    default_mean_iou: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def training_scale(width: float, height: float, min_size: int, max_size: int) -> float:
    """The factor torchvision's GeneralizedRCNNTransform resizes an image by."""
    short, long = min(width, height), max(width, height)
    return min(min_size / short, max_size / long)


def box_shapes(boxes: Sequence[np.ndarray], image_sizes: Sequence[tuple[int, int]],
               min_size: int, max_size: int) -> np.ndarray:
    """(N, 2) widths and heights of every box at the training scale; degenerate boxes dropped.
    ``image_sizes`` are (width, height) per image."""
    out = []
    for b, (w, h) in zip(boxes, image_sizes, strict=True):
        b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
        s = training_scale(w, h, min_size, max_size)
        wh = np.stack([b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], axis=1) * s
        out.append(wh[(wh > 1).all(axis=1)])
    return np.concatenate(out) if out else np.zeros((0, 2))


def kmeans_1d(values: np.ndarray, k: int, iters: int = 50) -> np.ndarray:
    """Sorted centres of a 1-D k-means, started at quantiles (deterministic)."""
    centres = np.quantile(values, (np.arange(k) + 0.5) / k)
    for _ in range(iters):
        assign = np.abs(values[:, None] - centres[None, :]).argmin(axis=1)
        new = np.array([values[assign == j].mean() if (assign == j).any() else centres[j]
                        for j in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    return np.sort(centres)


def spread(centres: np.ndarray, gap: float) -> np.ndarray:
    """Push sorted centres at least ``gap`` apart, keeping their mean."""
    out = np.array(centres, dtype=np.float64)
    for i in range(1, len(out)):
        out[i] = max(out[i], out[i - 1] + gap)
    return out - out.mean() + np.mean(centres)


def anchor_shapes(sizes: Sequence[float], ratios: Sequence[float]) -> np.ndarray:
    """(len(sizes) * len(ratios), 2) anchor widths and heights, torchvision's convention
    (ratio = h / w, area = size^2)."""
    out = []
    for s in sizes:
        for r in ratios:
            h = s * np.sqrt(r)
            out.append((s / np.sqrt(r), h))
    return np.asarray(out, dtype=np.float64)


def shape_iou(wh: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """IoU of same-centre boxes: (N, 2) x (M, 2) -> (N, M)."""
    inter = np.minimum(wh[:, None, 0], anchors[None, :, 0]) * \
        np.minimum(wh[:, None, 1], anchors[None, :, 1])
    union = wh.prod(axis=1)[:, None] + anchors.prod(axis=1)[None, :] - inter
    return inter / np.maximum(union, 1e-9)


def coverage(wh: np.ndarray, sizes: Sequence[float], ratios: Sequence[float]) -> tuple[float, float]:
    """(best possible recall at IoU 0.5, mean best IoU) of boxes by these anchors."""
    if len(wh) == 0:
        return 0.0, 0.0
    best = shape_iou(wh, anchor_shapes(sizes, ratios)).max(axis=1)
    return float((best >= BPR_IOU).mean()), float(best.mean())


def fit_anchors(wh: np.ndarray, levels: int, default_sizes: Sequence[int],
                default_ratios: Sequence[float], num_ratios: int = 3) -> AnchorFit:
    """Sizes (one per level) and ``num_ratios`` shapes from the boxes' own distribution."""
    d_bpr, d_iou = coverage(wh, default_sizes, default_ratios)
    if len(wh) < MIN_BOXES:
        return AnchorFit(list(map(int, default_sizes)), list(map(float, default_ratios)),
                         len(wh), False, d_bpr, d_bpr, d_iou, d_iou)
    log_ratio = np.log(wh[:, 1] / wh[:, 0])
    ratios = np.exp(spread(kmeans_1d(log_ratio, num_ratios), np.log(MIN_RATIO_STEP)))
    ratios = ratios.clip(*RATIO_RANGE)
    log_size = 0.5 * np.log(wh.prod(axis=1))
    sizes = np.exp(kmeans_1d(log_size, levels))
    sizes = np.maximum.accumulate(np.round(sizes).clip(8, None))
    for i in range(1, len(sizes)):  # strictly increasing: one distinct size per level
        sizes[i] = max(sizes[i], sizes[i - 1] + 1)
    ratios = [float(round(r, 3)) for r in ratios]
    sizes_i = [int(s) for s in sizes]
    bpr, iou = coverage(wh, sizes_i, ratios)
    return AnchorFit(sizes_i, ratios, len(wh), True, bpr, d_bpr, iou, d_iou)
