"""The older statistics ("percentile", "median", "layer"): the valid depth of a box's centred
inner region (box edges hold background) or, for hazards that run away from the camera
along the floor (a staircase, an escalator, whose centre is metres beyond where it begins),
of the box's bottom band, summarised by one robust number. Kept as the baselines the
contact statistic is compared with (`hazardnav experiment distance --statistic`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.depth_layers import nearest_layer, robust_with_index
from inference.distance.common import FLOOR_EXTENDED_CLASSES, DistanceError, Reading
from inference.distance.geometry import Frame, sample_box_ranges


@dataclass(frozen=True)
class InnerSettings:
    """statistic: "percentile" (the near surface; robust to background leaking in), "median",
    or "layer": the nearest layer (samples within layer_tol_m + layer_tol_rel * range of each
    other) holding at least layer_fraction of the valid samples, read at its median (small
    nearer things inside the box, clutter or a passing arm, then do not set the distance).
    percentile: which one, for "percentile". inner_fraction: the central share of the box's
    width and height read. grid: samples per axis. bottom_classes / bottom_fraction: classes
    read in the bottom bottom_fraction of the box height (full inner width) instead."""

    statistic: str = "percentile"
    percentile: float = 20.0
    inner_fraction: float = 0.5
    grid: int = 16
    bottom_classes: tuple[str, ...] = FLOOR_EXTENDED_CLASSES
    bottom_fraction: float = 0.25
    layer_fraction: float = 0.2
    layer_tol_m: float = 0.15
    layer_tol_rel: float = 0.05

    def __post_init__(self) -> None:
        if not (0 < self.inner_fraction <= 1):
            raise DistanceError(f"inner_fraction must be in (0, 1], got {self.inner_fraction}")
        if not (0 <= self.percentile <= 100):
            raise DistanceError(f"percentile must be in [0, 100], got {self.percentile}")

    @property
    def q(self) -> float:
        return 50.0 if self.statistic == "median" else self.percentile


def read_inner(f: Frame, s: InnerSettings) -> Reading:
    """Each box's inner region read with the older statistic."""
    bottom = f.cls.member(s.bottom_classes)
    samples, area, flat = sample_box_ranges(f.depth, f.boxes, f.intr, f.mount, s.inner_fraction, s.grid, bottom,
                                            s.bottom_fraction)
    if s.statistic == "layer":
        r_depth, n_valid, pick = nearest_layer(samples, s.layer_fraction, s.layer_tol_m, s.layer_tol_rel)
    else:
        r_depth, n_valid, pick = robust_with_index(samples, s.q)
    return Reading(r_depth, pick, flat, area, n_valid, np.zeros(f.n, bool), np.zeros(f.n, bool))
