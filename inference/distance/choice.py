"""Choosing the object's depth layer by rule: the FARTHEST layer holding a good share of the
box's samples within the floor-contact bound (an occluder or clutter in a box is in front of
the object, never behind it; the nearest, the robot's safe side, where the box is cut by the
image border), and setting aside each layer that continues below the box's lower edge
(the box outlines the object, so such a layer is something standing in front of it) for up
to a few rounds; with nothing left, the object is hidden and gets no distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.depth_layers import object_layer
from inference.distance.common import DistanceError, check_fraction
from inference.distance.contact import FloorContact
from inference.distance.geometry import Frame
from inference.distance.grid_read import GridRead


@dataclass(frozen=True)
class LayerSettings:
    """layer_tol_m / layer_tol_rel: consecutive sorted samples closer than
    tol_m + tol_rel * range are one layer. contact_q: the percentile of the chosen layer's raw
    samples that is its near part (before the near-part stage re-reads it). layer_fraction:
    the share a layer needs to count as large where no floor contact bounds the box;
    contact_layer_fraction: the same against a contact and in boxes cut by the bottom border
    (behind an occluder a small layer within the bound is still the object's visible part);
    beyond_layer_fraction: where nothing lies within the bound (the nearest such layer).
    spill_fraction / spill_rows_px / spill_rounds: a layer holding more than spill_fraction
    of the row read spill_rows_px below the lower edge continues past the box and is set
    aside, and the layer taken instead likewise up to spill_rounds more times (a person
    before a pillar; without it a second occluder's depth was the distance of escalators
    12 m away, read at 3-4 m). A narrow occluder (a pole, legs) crosses only a small share
    of a wide box's edge: more than 2 of 16 samples. grid: samples per axis."""

    layer_tol_m: float = 0.15
    layer_tol_rel: float = 0.05
    contact_q: float = 5.0
    layer_fraction: float = 0.2
    contact_layer_fraction: float = 0.1
    beyond_layer_fraction: float = 0.05
    spill_fraction: float = 0.15
    spill_rows_px: float = 2.0
    spill_rounds: int = 3
    grid: int = 16

    def __post_init__(self) -> None:
        if self.spill_rounds < 0:
            raise DistanceError(f"spill_rounds must be >= 0, got {self.spill_rounds}")
        check_fraction("beyond_layer_fraction", self.beyond_layer_fraction)
        check_fraction("spill_fraction", self.spill_fraction)


@dataclass
class LayerChoice:
    """Per box: the near part's range (NaN: none) and its sample's column, the chosen
    layer's [lo, hi], which boxes hold only occluders crossing the lower edge (hidden); and
    the rules' inputs a re-choice needs: which rows take the farthest layer, each row's
    large-layer share, which rows get the spill test."""

    r_depth: np.ndarray
    pick: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    hidden: np.ndarray
    far_rows: np.ndarray
    frac: np.ndarray
    check: np.ndarray


def choose_layer(f: Frame, c: FloorContact, g: GridRead, transparent: np.ndarray, s: LayerSettings) -> LayerChoice:
    """The rules' layer of every box."""
    # Farthest layer where the object's base is hidden: behind the floor-contact bound, or
    # where the bottom edge is above the horizon (something nearer hides the object's foot,
    # so a nearer layer in the box is more likely that than the object). Nearest layer (the
    # safe side) where the box is cut by the image's bottom border.
    far_rows = (c.on_floor | c.above) & ~g.beyond
    frac = np.where(c.on_floor & ~g.beyond, s.contact_layer_fraction,
                    np.where(g.beyond, s.beyond_layer_fraction, s.layer_fraction))
    # a box cut by the image's bottom border is near and large: its nearest layer (the safe
    # side) needs no more than a tenth of it either to be a surface of the object
    frac = np.where(c.cut, s.contact_layer_fraction, frac)
    check = far_rows & ~transparent & (f.boxes[:, 3] + s.spill_rows_px < f.intr.height)
    r_depth, pick, lo, hi, hidden = spill_layers(g.obj_samples, g.obj_sorted, g.bound, far_rows, frac,
                                                 g.below, check, s)
    return LayerChoice(r_depth, pick, lo, hi, hidden, far_rows, frac, check)


def rechoose(ch: LayerChoice, g: GridRead, rows: np.ndarray, s: LayerSettings) -> None:
    """Choose the layers of `rows` again (in place), after their below row changed."""
    ch.r_depth[rows], ch.pick[rows], ch.lo[rows], ch.hi[rows], ch.hidden[rows] = spill_layers(
        g.obj_samples[rows], g.obj_sorted[rows], g.bound[rows], ch.far_rows[rows], ch.frac[rows],
        g.below[rows], ch.check[rows], s)


def spill_layers(obj_samples: np.ndarray, obj_sorted: np.ndarray, bound: np.ndarray, far_rows: np.ndarray,
                 frac: np.ndarray, below: np.ndarray, check: np.ndarray, s: LayerSettings
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The layer choice with the spill test (`object_layer`, then up to s.spill_rounds more
    rounds): each row's near-part range, its column, its layer's [lo, hi], and which rows
    hold only occluders continuing below the box (hidden)."""
    r_depth, _, pick, lo, hi, hidden = object_layer(
        obj_samples, bound, far_rows, frac, s.layer_tol_m, s.layer_tol_rel, s.contact_q,
        below, check, s.spill_fraction * s.grid, sorted_samples=obj_sorted)
    # The kernel sets aside one layer that continues below the box; the layer it takes
    # instead can be a second occluder standing in front, which the same reasoning rules out.
    for _ in range(s.spill_rounds):
        tol = s.layer_tol_m + s.layer_tol_rel * hi
        with np.errstate(invalid="ignore"):
            same = (below >= (lo - tol)[:, None]) & (below <= (hi + tol)[:, None])
        k = np.flatnonzero(check & ~hidden & np.isfinite(r_depth)
                           & (same.sum(axis=1) > s.spill_fraction * s.grid))
        if not len(k):
            break
        # only what lies in front of the occluder's layer is left to choose from
        bound_k = lo[k] - (s.layer_tol_m + s.layer_tol_rel * lo[k])
        r2, _, p2, lo2, hi2, hid2 = object_layer(
            obj_samples[k], bound_k, far_rows[k], frac[k], s.layer_tol_m, s.layer_tol_rel,
            s.contact_q, below[k], check[k], s.spill_fraction * s.grid, sorted_samples=obj_sorted[k])
        gone = ~np.isfinite(r2) | hid2
        r_depth[k], hidden[k] = np.where(gone, np.nan, r2), gone
        pick[k], lo[k], hi[k] = p2, lo2, hi2
    return r_depth, pick, lo, hi, hidden
