"""Placing each reading in 3D: the point at the read range on the ray of the pixel the near
part came from, i.e. the hazard's near part, which is what clearance is about (not the box
centre: for a wide object seen obliquely that can be a metre off its near part); for the
floor method, the lower edge's centre on the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.camera import pixel_rays
from inference.distance.common import Reading
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame
from inference.distance.verdict import Verdict


@dataclass
class Placed:
    """Per box: the hazard point in the base and optical frames (N, 3; NaN rows without a
    distance) and its horizontal distance from the camera."""

    point_base: np.ndarray
    point_optical: np.ndarray
    distance_m: np.ndarray

    def drop(self, rows: np.ndarray) -> None:
        """No point for `rows` (a refused reading)."""
        self.point_base[rows] = np.nan
        self.point_optical[rows] = np.nan
        self.distance_m[rows] = np.nan


def place_points(f: Frame, c: FloorContact, r: Reading, v: Verdict) -> Placed:
    """The hazard points of the frame's readings."""
    n, intr = f.n, f.intr
    px = r.flat[np.arange(n), r.pick] if n else np.zeros(0, np.intp)
    if r.refined_px is not None:
        px = r.refined_px
    rc = pixel_rays(intr, px % intr.width, px // intr.width) @ c.rot.T
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(v.use_depth, r.r_depth, np.nan) / np.hypot(rc[:, 0], rc[:, 1])
    p_base = c.cam + rc * scale[:, None]
    p_base[v.use_floor] = c.base[v.use_floor]
    p_opt = (p_base - c.cam) @ c.rot  # mount.base_to_optical
    dist = np.hypot(p_base[:, 0] - c.cam[0], p_base[:, 1] - c.cam[1])
    return Placed(p_base, p_opt, dist)
