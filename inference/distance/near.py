"""Reading the chosen layer's near part, the object's nearest point, through the sensor
noise (sigma grows with z^2): first on the grid (each layer sample averaged with its
same-layer 3 x 3 neighbours, a low percentile), then densely around the grid's pick (every
pixel of that sample's cell in the layer, each averaged with its same-layer 5 x 5
neighbours, the nearest taken): a 16 x 16 grid samples a 300 px box every 19 px, so the
object's nearest pixels fall between samples. The dense 5 x 5 mean came closest to the truth
with the object's own pixels known (the experiment's oracle: 0.005 m^2 within the reach vs
0.048 for the grid's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.depth_layers import layer_near_part, refine_near_part
from inference.distance.choice import LayerChoice
from inference.distance.common import DistanceError
from inference.distance.geometry import Frame
from inference.distance.grid_read import GridRead


@dataclass(frozen=True)
class NearPartSettings:
    """smooth_q: the percentile of the 3 x 3-smoothed layer samples taken (`layer_near_part`;
    None: the layer rule's raw percentile stands). refine_cells / refine_half_px /
    refine_max_px: the dense re-read's window, refine_cells grid cells each way (at most
    refine_max_px pixels), each pixel averaged over a (2 refine_half_px + 1)^2 window
    (`refine_near_part`); refine_cells 0: off. grid, layer_tol_m / layer_tol_rel,
    floor_height_m / floor_height_rel: as the grid read's and the split's."""

    smooth_q: float | None = 2.0
    refine_cells: float = 0.5
    refine_half_px: int = 2
    refine_max_px: int = 6
    grid: int = 16
    layer_tol_m: float = 0.15
    layer_tol_rel: float = 0.05
    floor_height_m: float = 0.03
    floor_height_rel: float = 0.01

    def __post_init__(self) -> None:
        if self.refine_cells < 0 or self.refine_half_px < 0 or self.refine_max_px < 0:
            raise DistanceError("refine_cells, refine_half_px and refine_max_px must be >= 0, got "
                                f"{self.refine_cells}, {self.refine_half_px}, {self.refine_max_px}")
        if self.smooth_q is not None and not (0 <= self.smooth_q <= 100):
            raise DistanceError(f"smooth_q must be in [0, 100] or None, got {self.smooth_q}")


def read_near_part(f: Frame, g: GridRead, ch: LayerChoice, s: NearPartSettings) -> np.ndarray | None:
    """Re-read each box's near part (ch.r_depth and ch.pick, in place); the flat pixel the
    dense re-read placed it at (None with the re-read off: the grid sample's pixel stands)."""
    if s.smooth_q is not None:
        r_sm, pick_sm = layer_near_part(g.obj_samples, ch.lo, ch.hi, s.grid, s.smooth_q)
        use = np.isfinite(r_sm) & np.isfinite(ch.r_depth)
        ch.r_depth = np.where(use, r_sm, ch.r_depth)
        ch.pick = np.where(use, pick_sm, ch.pick)
    if not (s.refine_cells > 0 and f.n):
        return None
    b, n = f.boxes, f.n
    px_pick = g.flat[np.arange(n), ch.pick]
    cell_u = (b[:, 2] - b[:, 0]) / s.grid
    cell_v = (b[:, 3] - b[:, 1]) / s.grid
    ru = np.minimum(np.ceil(s.refine_cells * cell_u), s.refine_max_px).astype(np.int64)
    rv = np.minimum(np.ceil(s.refine_cells * cell_v), s.refine_max_px).astype(np.int64)
    bi = np.column_stack([np.floor(b[:, 0]), np.floor(b[:, 1]), np.ceil(b[:, 2]), np.ceil(b[:, 3])])
    r_ref, px_ref = refine_near_part(
        f.depth, g.rf, g.rz, f.mount.height, px_pick, ch.lo, ch.hi,
        np.isfinite(ch.r_depth), bi, ru, rv, s.refine_half_px, s.layer_tol_m, s.layer_tol_rel,
        s.floor_height_m, s.floor_height_rel)
    good = np.isfinite(r_ref) & np.isfinite(ch.r_depth)
    ch.r_depth = np.where(good, r_ref, ch.r_depth)
    return np.where(good, px_ref, px_pick)
