"""The learned second look at the layer choice: every depth layer of a box is scored once
more (`score_layers`: its share and place in the box, its range against the floor contact,
whether it continues past the box's top, sides or bottom, whether the rules chose it), and
the best-scoring one is taken where that is not the rules' choice. A heavily occluded box
can hold a background layer within a far floor contact, or an occluder filling most of it,
which no fixed rule told from the object. The weights are fitted to the whole estimator's
squared position error, so they live here beside the stage that reads them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.depth_layers import LAYER_FEATURES, score_layers
from inference.distance.choice import LayerChoice
from inference.distance.common import FLOOR_EXTENDED_CLASSES, DistanceError
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame
from inference.distance.grid_read import GridRead

# The learned layer scorer's weights, one per inference.depth_layers.LAYER_FEATURES name, fitted
# by app.experiments.distance_fit.fit_layer_scorer on the synthetic frames of `experiment
# distance --seed` 0, 1, 2, 4, 5, 6, 8, 9, 10 and 11 (seeds 3, 7 and 12 held out):
# `hazardnav experiment distance-fit STORE0 STORE1 ... STORE11` prints them.
LAYER_SCORER_WEIGHTS: tuple[float, ...] = (
    2.2879, 3.1089, -4.2596, 0.4053, -6.2143, -1.2720, 2.2497, -0.2301, 3.4520, 0.5122,
    2.3913, -0.2405, -1.0628, -0.8557, 1.1983, -3.3674, -1.5300, -0.5411, 5.2336, 1.5905,
    -0.2766, -1.4031, -1.1853, -0.8501, -3.1599, 2.0681, -2.2997, 2.2626, 2.5624, -2.6986,
    2.2785,
)


@dataclass(frozen=True)
class ScorerSettings:
    """layer_weights: one per LAYER_FEATURES name (None: the rules' choice stands).
    layer_candidates: how many of a box's largest layers are scored. ring_offset_px: how far
    outside the box's top, left and right edges the continuation features read.
    force_layer: the fit's probe: take candidate k (range order) wherever a box has it.
    bottom_classes: the floor-extended classes (a feature flag). grid, layer_tol_m /
    layer_tol_rel, floor_height_m / floor_height_rel: as the grid read's and the split's."""

    layer_weights: tuple[float, ...] | None = LAYER_SCORER_WEIGHTS
    layer_candidates: int = 10
    ring_offset_px: float = 3.0
    force_layer: int | None = None
    bottom_classes: tuple[str, ...] = FLOOR_EXTENDED_CLASSES
    grid: int = 16
    layer_tol_m: float = 0.15
    layer_tol_rel: float = 0.05
    floor_height_m: float = 0.03
    floor_height_rel: float = 0.01

    def __post_init__(self) -> None:
        if self.layer_weights is not None and len(self.layer_weights) != len(LAYER_FEATURES):
            raise DistanceError(f"layer_weights needs {len(LAYER_FEATURES)} numbers (one per feature: "
                                f"{', '.join(LAYER_FEATURES)}), got {len(self.layer_weights)}")
        if self.layer_candidates < 1:
            raise DistanceError(f"layer_candidates must be >= 1, got {self.layer_candidates}")


def rescore_layers(f: Frame, c: FloorContact, g: GridRead, ch: LayerChoice, transparent: np.ndarray,
                   want_features: bool, s: ScorerSettings) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Take the best-scoring layer where it is not the rules' one (in place); with
    want_features, every box's candidates' features (N, layer_candidates, F) and how many
    the scorer chose among (0 where it did not choose), else (None, None)."""
    if s.layer_weights is None or not f.n:
        return None, None
    flags = np.column_stack([c.on_floor, c.above, c.cut, transparent, f.cls.member(s.bottom_classes)])
    new_lo, new_hi, n_cand, feats = score_layers(
        g.obj_samples, g.below, f.depth, g.rf, g.rz, f.mount.height, f.boxes, ch.lo, ch.hi,
        g.bound, c.r_floor, flags, np.asarray(s.layer_weights), s.grid, s.layer_tol_m, s.layer_tol_rel,
        s.floor_height_m, s.floor_height_rel, s.ring_offset_px, s.layer_candidates, want_features,
        s.force_layer, ~ch.hidden & np.isfinite(ch.r_depth), sorted_samples=g.obj_sorted)
    chose = n_cand >= 2  # (rows not scored, occluder-only or without depth, have no candidates)
    k = np.flatnonzero(chose & np.isfinite(new_lo))
    if len(k):
        ch.lo[k], ch.hi[k] = new_lo[k], new_hi[k]
        ch.r_depth[k] = ch.lo[k]
        with np.errstate(invalid="ignore"):
            inl = (g.obj_samples[k] >= ch.lo[k, None]) & (g.obj_samples[k] <= ch.hi[k, None])
        ch.pick[k] = np.argmin(np.where(inl, g.obj_samples[k], np.inf), axis=1)
    if not want_features:
        return None, None
    return feats, np.where(chose, n_cand, 0)
