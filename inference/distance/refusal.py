"""The optional refusal of readings the refusal predictor expects to be badly off: a
log-linear model of each reading's squared position error over what the estimator saw (the
scorer's softmax over the candidate layers, the valid share, the depth against the floor
contact, the box's size, place and class; inference/distance_refusal.py). On held-out seeds
it catches half the gross misses, but three of four readings it refuses were fine, so it is
off by default; the prediction is kept in the result either way for the fits to read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.distance.common import METHOD_NONE, DistanceError, Reading
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame
from inference.distance.point import Placed
from inference.distance.scoring import LAYER_SCORER_WEIGHTS
from inference.distance.verdict import Verdict
from inference.distance_refusal import (
    REFUSAL_FEATURES,
    REFUSAL_WEIGHTS,
    predicted_sq_error,
    refusal_features,
)


@dataclass(frozen=True)
class RefusalSettings:
    """refuse_unreliable: refuse a reading predicted worse than refuse_sq_m2 (1 m^2: a metre
    of error cannot tell the zones apart), with the reason ("ambiguous layers: ..."). Off by
    default: on the 13 held-out seeds (3, 7, 12, 13-22) only 24 % of the readings it refuses
    are really more than 1 m^2 off, and it takes a distance from 7.1 % of the boxes; it does
    halve the gross misses (320 -> 160) and cut the MSE from 0.74 to 0.18 m^2 (docs/experiments.md).
    refusal_weights: one per REFUSAL_FEATURES name (`hazardnav experiment
    distance-refusal-fit`). layer_weights: the scorer's, whose softmax it reads."""

    refuse_unreliable: bool = False
    refusal_weights: tuple[float, ...] = REFUSAL_WEIGHTS
    refuse_sq_m2: float = 1.0
    layer_weights: tuple[float, ...] | None = LAYER_SCORER_WEIGHTS

    def __post_init__(self) -> None:
        if len(self.refusal_weights) != len(REFUSAL_FEATURES):
            raise DistanceError(f"refusal_weights needs {len(REFUSAL_FEATURES)} numbers (one per feature: "
                                f"{', '.join(REFUSAL_FEATURES)}), got {len(self.refusal_weights)}")
        if not self.refuse_sq_m2 > 0:
            raise DistanceError(f"refuse_sq_m2 must be > 0, got {self.refuse_sq_m2}")


def judge_reliability(f: Frame, c: FloorContact, r: Reading, v: Verdict, p: Placed, s: RefusalSettings,
                      skip: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Each box's REFUSAL_FEATURES and predicted squared error (NaN without a reading), or
    (None, None) without the scorer's candidates; with refuse_unreliable the readings
    predicted too far off lose their method, point and distance (in place). Rows in `skip`
    (read inside a mask: the predictor was fitted on box readings) are not judged."""
    if r.layer_features is None or r.layer_count is None or s.layer_weights is None:
        return None, None
    x = refusal_features(f.boxes, f.intr.width, f.intr.height, v.valid_share,
                         np.where(v.enough, r.r_depth, np.nan), c.r_floor, p.distance_m, v.use_floor, f.cls,
                         r.layer_features, r.layer_count, np.asarray(s.layer_weights))
    read = v.use_depth | v.use_floor
    if skip is not None:
        read = read.copy()
        read[skip] = False
    pred_sq = np.where(read, predicted_sq_error(x, s.refusal_weights), np.nan)
    if s.refuse_unreliable:
        with np.errstate(invalid="ignore"):
            refuse = np.flatnonzero(read & (pred_sq > s.refuse_sq_m2))
        if len(refuse):
            v.method[refuse] = METHOD_NONE
            multi = x[refuse, REFUSAL_FEATURES.index("multi")] > 0
            p_top = x[refuse, REFUSAL_FEATURES.index("p_top")]
            v.reason[refuse] = np.array([
                (f"ambiguous layers: predicted squared position error {e:.2g} m^2 > {s.refuse_sq_m2:g} m^2 "
                 f"(the layer read has probability {q:.2f} among {k} candidate layers)") if m else
                (f"unreliable reading: predicted squared position error {e:.2g} m^2 > {s.refuse_sq_m2:g} m^2 "
                 "(no other depth layer in the box to weigh it against)")
                for e, q, k, m in zip(pred_sq[refuse], p_top, r.layer_count[refuse], multi, strict=True)],
                dtype=object)
            p.drop(refuse)
    return x, pred_sq
