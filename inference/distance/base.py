"""An object standing on the floor is at its floor contact: where the layer chosen lies far
in front of the contact and the box holds a surface AT the contact, that surface is the
object's base, and what hangs in front without reaching the floor (a sign, a table top, a
railing) is an occluder. The base seen below such an occluder is often too small a share of
the box for the layer rules, so this stage takes it by its place, not its size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.depth_layers import window_stats
from inference.distance.choice import LayerChoice
from inference.distance.common import DistanceError
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame
from inference.distance.grid_read import GridRead


@dataclass(frozen=True)
class BaseSettings:
    """contact_min_samples: on-floor boxes (not glass, not overhead_classes, whose underside
    rises toward the camera above a far contact) whose layer lies well in front of the
    contact (nearer than floor_contact / glass_ratio - glass_margin_m) take the layer formed
    by the non-floor samples from the nearest of the bottom edge's contacts (less the
    contact tolerance contact_tol_rel / contact_tol_m) to the bound, when there are at least
    this many. 0: off."""

    contact_min_samples: int = 5
    contact_tol_rel: float = 0.05
    contact_tol_m: float = 0.1
    glass_ratio: float = 1.25
    glass_margin_m: float = 0.25
    overhead_classes: tuple[str, ...] = ("escalator",)

    def __post_init__(self) -> None:
        if self.contact_min_samples < 0:
            raise DistanceError(f"contact_min_samples must be >= 0, got {self.contact_min_samples}")


def take_contact_base(f: Frame, c: FloorContact, g: GridRead, ch: LayerChoice, transparent: np.ndarray,
                      s: BaseSettings) -> None:
    """Where an object's base shows at its contact, that base is its layer (in place)."""
    if not s.contact_min_samples > 0:
        return
    with np.errstate(invalid="ignore"):
        far_in_front = ch.hi < c.r_floor / s.glass_ratio - s.glass_margin_m
    k = np.flatnonzero(c.on_floor & ~g.beyond & ~transparent & ~ch.hidden & np.isfinite(ch.r_depth)
                       & far_in_front)
    k = k[~f.cls.member(s.overhead_classes, k)]
    if not len(k):
        return
    # the samples from the nearest of the bottom edge's contacts (less the tolerance) to the
    # bound are the base; they are the layer (the window is the contact's tolerance wide),
    # its near part read like any layer's
    lo_c = np.fmin(c.r_floor[k], np.fmin(c.r3[1, k], c.r3[2, k])) * (1 - s.contact_tol_rel) - s.contact_tol_m
    cnt, col, vmin, vmax = window_stats(g.obj_samples, k, lo_c, g.bound[k])
    keep = cnt >= s.contact_min_samples
    k = k[keep]
    ch.pick[k], ch.lo[k], ch.hi[k], ch.r_depth[k] = col[keep], vmin[keep], vmax[keep], vmin[keep]
