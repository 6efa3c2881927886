"""The top an object stands on is not an occluder: for an object on a desk, a table or a
shelf every layer of its box seems to continue below the lower edge, because the top meets
that edge at the object's own range, so the spill test would hide it. Followed down the
image, an occluder standing in front goes down toward the floor, while a top clearly above
the floor stays at its height until its front edge, and the box holds something rising above
it; such below-row samples are not counted and the layers are chosen again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.depth_layers import support_below
from inference.distance.choice import LayerChoice, LayerSettings, rechoose
from inference.distance.common import DistanceError
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame
from inference.distance.grid_read import GridRead


@dataclass(frozen=True)
class SupportSettings:
    """For boxes the spill test leaves hidden whose lower edge is below the horizon (a top is
    seen only from above it), the below-row samples that are a top (`support_below`): at
    least support_min_height_m above the floor; followed down the image (holes up to
    support_gap_px skipped, at most support_max_px rows) they never go more than
    support_drop_m lower before they end in a front edge (the range jumps farther) or their
    range falls by more than their height did plus support_drop_m (a horizontal top); and
    the box holds two samples at the top's range more than support_rise_m above it (a box
    showing only the top stays hidden). On a real Kinect frame a dice and a book on a desk
    got no distance without it; it changes 3 of 2069 simulated boxes (seeds 0-2: from no
    distance to within 0.42 m). support_drop_m 0: off. floor_height_m / floor_height_rel and
    layer_tol_m / layer_tol_rel: as the grid read's and the layer split's."""

    support_min_height_m: float = 0.15
    support_drop_m: float = 0.1
    support_rise_m: float = 0.05
    support_gap_px: int = 2
    support_max_px: int = 48
    floor_height_m: float = 0.03
    floor_height_rel: float = 0.01
    layer_tol_m: float = 0.15
    layer_tol_rel: float = 0.05

    def __post_init__(self) -> None:
        if self.support_drop_m < 0 or self.support_rise_m < 0 or self.support_gap_px < 0 or self.support_max_px < 1:
            raise DistanceError("support_drop_m, support_rise_m and support_gap_px must be >= 0 and "
                                f"support_max_px >= 1, got {self.support_drop_m}, {self.support_rise_m}, "
                                f"{self.support_gap_px}, {self.support_max_px}")


def set_aside_supports(f: Frame, c: FloorContact, g: GridRead, ch: LayerChoice, s: SupportSettings,
                       layers: LayerSettings) -> None:
    """Drop the supports' samples from the below row (NaN; the scorer's spill features read
    it too) and choose those boxes' layers again, in place."""
    seen_on = ch.hidden & c.on_floor  # (a top is seen only from above it: below the horizon)
    if not (s.support_drop_m > 0 and seen_on.any()):
        return
    sup = support_below(f.depth, g.rf, g.rz, f.mount.height, g.below_u, g.below_v, seen_on, g.below,
                        g.obj_samples, g.flat, s.floor_height_m, s.floor_height_rel, s.layer_tol_m,
                        s.layer_tol_rel, s.support_min_height_m, s.support_drop_m, s.support_rise_m,
                        s.support_gap_px, s.support_max_px)
    k = np.flatnonzero(sup.any(axis=1))
    if len(k):
        g.below[k] = np.where(sup[k], np.nan, g.below[k])
        rechoose(ch, g, k, layers)
