"""Reading a box's depth for the contact statistic: one fixed grid of samples over the box,
each turned into its horizontal range and its height above the floor, floor-height samples
dropped (floor seen between legs or beside a thin object is not the object), the floor
contact's bound beyond which nothing can be the object, and the row of samples just below
the box's lower edge that tells an occluder (it continues below) from the object (below an
object on the floor is floor). Everything later reads these arrays, sorted once per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.depth_layers import contact_samples
from inference.distance.common import DistanceError
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame, grid_pixels, range_factor, rise_factor


@dataclass(frozen=True)
class GridSettings:
    """grid: samples per axis (grid x grid per box). contact_region: (width, height)
    fractions of the box read, centred horizontally, from the bottom edge up.
    contact_tol_rel / contact_tol_m: slack of the floor-contact bound (depth noise, box
    jitter). floor_height_m / floor_height_rel: samples this close to the floor plane (plus
    a share of their range, for noise) are floor. min_valid_pixels: fewer samples than this
    (or than the valid ones) within the bound, and the box is read unbounded ("beyond": its
    opaque near part lies just past the contact, as for a glass railing whose lower edge
    set the box's bottom). spill_rows_px: how far below the lower edge the below row is."""

    grid: int = 16
    contact_region: tuple[float, float] = (1.0, 1.0)
    contact_tol_rel: float = 0.05
    contact_tol_m: float = 0.1
    floor_height_m: float = 0.03
    floor_height_rel: float = 0.01
    min_valid_pixels: int = 12
    spill_rows_px: float = 2.0

    def __post_init__(self) -> None:
        if self.grid < 1:
            raise DistanceError(f"grid must be >= 1, got {self.grid}")
        if self.spill_rows_px < 0:
            raise DistanceError(f"spill_rows_px must be >= 0, got {self.spill_rows_px}")


@dataclass
class GridRead:
    """Per box: the floor-contact bound (inf where unknown or beyond), the non-floor samples
    (N, grid^2; NaN = none or floor) and the same sorted, their flat pixel indices, the
    region's area in pixels, the count of samples with a return, which boxes hold nothing
    within the bound (beyond), the below row's non-floor ranges (N, grid) with its columns
    and row, and the camera's per-pixel range and rise factors."""

    bound: np.ndarray
    obj_samples: np.ndarray
    obj_sorted: np.ndarray
    flat: np.ndarray
    area: np.ndarray
    n_valid: np.ndarray
    beyond: np.ndarray
    below: np.ndarray
    below_u: np.ndarray
    below_v: np.ndarray
    rf: np.ndarray
    rz: np.ndarray


def read_grid(f: Frame, c: FloorContact, s: GridSettings) -> GridRead:
    """The grid read of every box, in one pass (`contact_samples`)."""
    b, intr, mount = f.boxes, f.intr, f.mount
    rf, rz = range_factor(intr, mount), rise_factor(intr, mount)  # (cached per camera)
    fx, fy = s.contact_region
    w_, h_ = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    region = np.column_stack([b[:, 0] + 0.5 * (1 - fx) * w_, b[:, 3] - fy * h_,
                              b[:, 2] - 0.5 * (1 - fx) * w_, b[:, 3]])
    bound = np.where(c.on_floor, c.edge_range() * (1 + s.contact_tol_rel) + s.contact_tol_m, np.inf)
    us, vs, area = grid_pixels(0.5 * (region[:, 0] + region[:, 2]), 0.5 * (region[:, 2] - region[:, 0]),
                               0.5 * (region[:, 1] + region[:, 3]), 0.5 * (region[:, 3] - region[:, 1]),
                               s.grid, intr.width, intr.height)
    _samples, obj_samples, flat, n_valid, n_in = contact_samples(
        f.depth, rf, rz, mount.height, us, vs, s.floor_height_m, s.floor_height_rel, bound)
    beyond = c.on_floor & (n_valid > 0) & (n_in < np.minimum(s.min_valid_pixels, n_valid))
    # nothing at or before the contact: what the depth says, unbounded (the nearest layer)
    bound[beyond] = np.inf
    below, below_u, below_v = below_edge_ranges(f, rf, rz, s)
    # one sort of the frame's samples serves every layer split and the scorer
    return GridRead(bound, obj_samples, np.sort(obj_samples, axis=1), flat, area, n_valid, beyond,
                    below, below_u, below_v, rf, rz)


def below_edge_ranges(f: Frame, rf: np.ndarray, rz: np.ndarray, s: GridSettings
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal ranges of a row of `s.grid` samples across each box's width,
    `s.spill_rows_px` below its lower edge (N, grid); NaN where there is no return or the
    sample is floor (an object standing on the floor has floor below it). Also the samples'
    columns (N, grid) and row (N,), where the support test follows them down."""
    boxes = f.boxes
    h, w = f.depth.shape
    t = (np.arange(s.grid) + 0.5) / s.grid
    us = np.minimum(np.maximum((boxes[:, :1] + (boxes[:, 2:3] - boxes[:, :1]) * t).astype(np.intp), 0), w - 1)
    vs = np.minimum(np.maximum((boxes[:, 3] + s.spill_rows_px).astype(np.intp), 0), h - 1)
    # the grid read's kernel on one row of samples: the same float32 range and floor test
    _, obj, _, _, _ = contact_samples(f.depth, rf, rz, f.mount.height, us, vs[:, None], s.floor_height_m,
                                      s.floor_height_rel, np.full(len(us), np.inf))
    return obj, us, vs
