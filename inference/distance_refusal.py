"""The distance estimator's optional refusal predictor (`DistanceSettings.refuse_unreliable`):
each reading's squared map-position error, predicted from what the estimator saw of its box,
so a reading expected to be more than refuse_sq_m2 off can be given as "no distance" with
the reason instead of a number. A log-linear model (the weights' dot product with the
features is the log of the expected squared error), fitted by
`app.experiments.distance_fit.fit_refusal`; `hazardnav experiment distance-refusal-fit` refits it.
Off by default: on held-out seeds it halves the gross misses, but three of four readings it
refuses were fine (docs/experiments.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from inference.depth_layers import LAYER_FEATURES

# The refusal predictor's features (`refusal_features`), one row per box: its reading's
# inputs that tell a clear box from an ambiguous one. Classes outside REFUSAL_CLASSES have
# no class feature set.
REFUSAL_CLASSES: tuple[str, ...] = ("escalator", "moving_walkway", "elevator", "glass_door", "staircase",
                                    "display_cabinet", "furniture", "person")
REFUSAL_FEATURES: tuple[str, ...] = (
    "bias", "valid_share", "on_floor", "logratio", "abslogratio", "logrange", "floor_method", "box_h", "box_w",
    "box_bottom", "top_edge", "side_edge", "bottom_edge", *(f"class_{c}" for c in REFUSAL_CLASSES),
    "multi", "p_top", "margin", "entropy", "candidates", "spread", "spread_max", "switched",
)
# Its weights (log of the predicted squared error is their dot product with the features),
# fitted by app.experiments.distance_fit.fit_refusal on the same seeds as the layer scorer
# (0, 1, 2, 4, 5, 6, 8, 9, 10, 11): `hazardnav experiment distance-refusal-fit STORE0 ... STORE11`
# prints them (with `--held-out STORE` per seed not fitted on: what refusing does there).
REFUSAL_WEIGHTS: tuple[float, ...] = (
    4.2929, -2.7385, -1.8625, -0.0427, 1.0093, -0.6482, -0.3520, -1.8652, 0.4431, -1.5417, -0.7603, -0.2104,
    -0.8664, 0.9804, 0.4654, 1.2941, 0.6506, 0.8201, -0.1155, -1.0721, -0.3173, 0.1324, 0.8314, -1.2100,
    2.0359, 0.6672, 0.2924, -0.7698, -0.6423,
)


def refusal_features(boxes: np.ndarray, width: int, height: int, valid_share: np.ndarray, range_m: np.ndarray,
                     floor_range_m: np.ndarray, distance_m: np.ndarray, floor_method: np.ndarray,
                     classes: Sequence[str] | Any, layer_features: np.ndarray, layer_count: np.ndarray,
                     layer_weights: np.ndarray) -> np.ndarray:
    """The refusal predictor's inputs, (N, len(REFUSAL_FEATURES)): what the estimator saw of
    each box and its reading. Box: the share of its grid with a return, the depth read
    against the floor contact (log ratio; 0 without a contact), log distance, whether the
    floor plane gave it, its size and place in the image, whether it touches the top, a side
    or the bottom border, its class. Where the layer scorer chose among two or more candidate
    layers (`layer_count`), its softmax over their scores (`layer_weights`): the probability
    of the layer read (the rules' one where the scorer kept it), the top two scores' margin,
    the entropy, the number of candidates, and the spread of the candidates' median ranges
    around the one read (probability-weighted squared, and the largest among those above
    0.1): a gross miss is a wrong pick among layers metres apart, so its size is their
    distance; and whether the scorer overrode the rules' layer. Cheap: one (N, K, F)
    product, as the scorer's."""
    if hasattr(classes, "member"):  # inference.distance's per-frame class codes
        member = classes.member
    else:
        names = np.asarray(list(classes), dtype=object)

        def member(which: tuple[str, ...]) -> np.ndarray:
            return np.isin(names, list(which))
    b = np.asarray(boxes, np.float64)
    n = len(b)
    x = np.zeros((n, len(REFUSAL_FEATURES)))
    col = REFUSAL_FEATURES.index
    onf = np.isfinite(floor_range_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        lr = np.where(onf & np.isfinite(range_m), np.log(np.maximum(range_m, 1e-3) / floor_range_m), 0.0)
        x[:, col("logrange")] = np.log(np.maximum(np.nan_to_num(distance_m, nan=0.1), 0.1))
    x[:, col("bias")] = 1.0
    x[:, col("valid_share")] = valid_share
    x[:, col("on_floor")] = onf
    x[:, col("logratio")] = lr
    x[:, col("abslogratio")] = np.abs(lr)
    x[:, col("floor_method")] = floor_method
    x[:, col("box_h")] = (b[:, 3] - b[:, 1]) / height
    x[:, col("box_w")] = (b[:, 2] - b[:, 0]) / width
    x[:, col("box_bottom")] = b[:, 3] / height
    x[:, col("top_edge")] = b[:, 1] <= 1
    x[:, col("side_edge")] = (b[:, 0] <= 1) | (b[:, 2] >= width - 1)
    x[:, col("bottom_edge")] = b[:, 3] >= height - 2
    for c in REFUSAL_CLASSES:
        x[:, col(f"class_{c}")] = member((c,))
    rows = np.flatnonzero(np.asarray(layer_count) >= 2)
    if len(rows):
        f = np.asarray(layer_features, np.float64)[rows]
        k = np.asarray(layer_count)[rows]
        kk = f.shape[1]
        valid = np.arange(kk)[None, :] < k[:, None]
        sc = np.where(valid, f @ np.asarray(layer_weights, np.float64), -np.inf)
        r = np.arange(len(rows))
        pick = np.argmax(sc, axis=1)
        chosen = (f[..., LAYER_FEATURES.index("chosen")] > 0) & valid
        # the scorer keeps the rules' layer where its best candidate is one
        eff = np.where(chosen[r, pick], np.argmax(chosen, axis=1), pick)
        top2 = -np.sort(-sc, axis=1)[:, :2]
        e = np.where(valid, np.exp(sc - top2[:, :1]), 0.0)
        p = e / e.sum(axis=1, keepdims=True)
        med = np.exp(f[..., LAYER_FEATURES.index("logmed")])
        d2 = np.where(valid, (med - med[r, eff][:, None]) ** 2, 0.0)
        x[rows, col("multi")] = 1.0
        x[rows, col("p_top")] = p[r, eff]
        x[rows, col("margin")] = np.minimum(top2[:, 0] - top2[:, 1], 10.0) / 10.0
        x[rows, col("entropy")] = -(p * np.log(p + 1e-12)).sum(axis=1)
        x[rows, col("candidates")] = k / 10.0
        x[rows, col("spread")] = np.log1p((p * d2).sum(axis=1))
        x[rows, col("spread_max")] = np.log1p(np.sqrt(np.where(p > 0.1, d2, 0.0).max(axis=1)))
        x[rows, col("switched")] = ~chosen[r, pick]  # the scorer overrode the rules' layer
    return x


def predicted_sq_error(features: np.ndarray, weights: Sequence[float]) -> np.ndarray:
    """The refusal predictor's squared position error (m^2) per row of `refusal_features`:
    exp of the weights' dot product (a log-linear mean, fitted by `fit_refusal`)."""
    return np.exp(np.clip(np.asarray(features) @ np.asarray(weights, np.float64), -30.0, 30.0))
