"""Reading a hazard's distance inside its instance mask instead of its box: a box cannot say
which of its depth pixels are the object (an occluder, the floor, the room behind all share
it), a mask can. Where a box carries a mask, this stage reads the mask's pixels only: eroded
2 px (edge pixels mix the object with what lies beside it, and a predicted mask spills a
pixel or two), floor-height pixels dropped (not for the classes lying along the floor), each
pixel averaged with its same-mask neighbours (the sensor's noise grows with z^2), then a low
percentile of their horizontal ranges, the object's nearest robust point, placed on the ray
(K^-1, `pixel_rays`, as the box path places its reading) of the centre of the pixels that
near. Glass is transparent to the depth sensor: its pane reaches its floor line, so the
floor contact at the mask's bottom (`contact.floor_contact` at each column's lowest mask
pixel, the nearest) stands in where it is nearer than what depth the mask holds within that
contact's bound, or where the mask holds too few returns; glass cut by the image's bottom
border whose mask reads through it gets no distance. The box estimator still reads every
box; this stage replaces the rows that carry a mask (`overlay_masks`), so boxes without one
are read exactly as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from inference.distance.common import (
    FLOOR_EXTENDED_CLASSES,
    METHOD_DEPTH,
    METHOD_FLOOR,
    METHOD_NONE,
    Classes,
    DistanceError,
    Reading,
    check_fraction,
)
from inference.distance.contact import ContactSettings, FloorContact, floor_contact
from inference.distance.geometry import Frame, range_factor, rise_factor
from inference.distance.grid_read import GridSettings
from inference.distance.verdict import Verdict


@dataclass(frozen=True)
class MaskSettings:
    """mask_erode_px: the mask is eroded by this many pixels (3 x 3 steps) before it is read:
    a mask's edge pixels straddle a depth edge (the sensor mixes the object with what lies
    beside it there) and a predicted mask is a pixel or two off, spilling onto an occluder in
    front or the floor, whose nearer depth a low percentile would take. 2 px: on seed 0's true
    masks it costs little (MSE 0.019 m^2 with 0 px, 0.024 with 1, 0.025 with 2) and makes a
    mask 2 px too large harmless (0.035 m^2 where 1 px of erosion leaves 3.2), while a
    pole 5 px wide keeps its centre line. Where erosion leaves fewer pixels than the read
    needs (below), the whole mask is read; where it leaves enough pixels but too few of them
    return depth, the object's own pixels gave none (beyond the reach): the returns on its
    edge are what surrounds it and are not read (they were the gross misses of spilled masks).
    mask_smooth_px: each pixel's range is the mean of the valid same-mask pixels in a window
    this wide (1: off; seed 0 true masks: 0.048 m^2 without, 0.024 with 5), so one noisy
    pixel is not the nearest. mask_q: the percentile of those smoothed ranges taken as the
    object's distance (its nearest robust point; seed 0 true masks: 1 -> 0.022, 2 -> 0.024,
    5 -> 0.030, 10 -> 0.050 m^2; 2 keeps a margin against spilled pixels). mask_centre: the
    reading is placed at the centre of the pixels that near, not at the percentile's own
    pixel (on a broad surface facing the camera the nearest pixel under noise lies anywhere
    within sqrt(2 * range * noise) of the true one: 0.031 -> 0.024 m^2).
    min_valid_pixels / min_valid_fraction: fewer valid pixels than both (of the mask's area)
    and the depth is not read. floor_height_m / floor_height_rel: pixels this near the floor
    plane are floor, dropped unless that leaves too few, or the class is one of
    mask_floor_classes (a walkway's belt, a staircase's first step, an escalator's landing lie
    at floor height and are the object's nearest part). glass_ratio / glass_margin_m: glass
    cut by the image's bottom border reads through itself beyond the border's floor range *
    glass_ratio + glass_margin_m, as in VerdictSettings."""

    mask_erode_px: int = 2
    mask_smooth_px: int = 5
    mask_q: float = 2.0
    min_valid_pixels: int = 12
    min_valid_fraction: float = 0.05
    floor_height_m: float = 0.03
    floor_height_rel: float = 0.01
    glass_ratio: float = 1.25
    glass_margin_m: float = 0.25
    mask_floor_classes: tuple[str, ...] = FLOOR_EXTENDED_CLASSES
    mask_centre: bool = True

    def __post_init__(self) -> None:
        if self.mask_erode_px < 0 or self.mask_smooth_px < 1:
            raise DistanceError(f"mask_erode_px must be >= 0 and mask_smooth_px >= 1, got "
                                f"{self.mask_erode_px}, {self.mask_smooth_px}")
        if not (0 <= self.mask_q <= 100):
            raise DistanceError(f"mask_q must be in [0, 100], got {self.mask_q}")
        check_fraction("min_valid_fraction", self.min_valid_fraction)


def mask_bitmaps(masks: Sequence[Any] | None, n: int, height: int, width: int
                 ) -> list[np.ndarray | None] | None:
    """Each box's mask as a bool (height, width) bitmap: a bitmap as given, a stored mask dict
    (labeling.masks: polygons and/or RLE) decoded, None kept; None when no box has one."""
    if masks is None:
        return None
    if len(masks) != n:
        raise DistanceError(f"{n} boxes but {len(masks)} masks")
    if all(m is None for m in masks):
        return None
    from labeling.masks import to_bitmap

    out: list[np.ndarray | None] = []
    for i, m in enumerate(masks):
        if m is None:
            out.append(None)
            continue
        bm = to_bitmap(m, height, width) if isinstance(m, dict) else np.asarray(m, bool)
        if bm.shape != (height, width):
            raise DistanceError(f"mask {i} has shape {bm.shape}, the depth image {height}x{width}")
        out.append(bm if bm.any() else None)
    return None if all(m is None for m in out) else out


@dataclass
class MaskRead:
    """For the boxes with a mask (`rows`): the read range (NaN: none), the flat pixel index it
    was read at (-1: none), the valid pixels read and the mask's area; and the floor contact
    at the mask's bottom (`floor_contact` at each column's lowest mask pixel): the nearest
    column's range (NaN: no column on the floor with a measurable contact) and base point,
    the farthest's (the bound nothing of an object standing there lies beyond), and whether
    a column's lowest pixel is on the image's bottom border (cut) and that border's range."""

    rows: np.ndarray
    r_depth: np.ndarray
    px: np.ndarray
    n_valid: np.ndarray
    area: np.ndarray
    r_contact: np.ndarray
    base: np.ndarray
    r_far: np.ndarray
    cut: np.ndarray
    r_cut: np.ndarray


def read_masks(f: Frame, masks: list[np.ndarray | None], transparent: np.ndarray, s: MaskSettings,
               cs: ContactSettings, gs: GridSettings) -> MaskRead:
    """The mask reading of every box that has one; glass (`transparent`) is read only within
    its contact's bound (what lies past it is the room seen through the pane)."""
    rows = np.array([i for i, m in enumerate(masks) if m is not None], np.intp)
    n = len(rows)
    rf, rz = range_factor(f.intr, f.mount), rise_factor(f.intr, f.mount)
    out = MaskRead(rows, np.full(n, np.nan), np.full(n, -1, np.intp), np.zeros(n), np.zeros(n),
                   np.full(n, np.nan), np.full((n, 3), np.nan), np.full(n, np.nan), np.zeros(n, bool),
                   np.full(n, np.nan))
    floor_ok = ~f.cls.member(s.mask_floor_classes)
    for k, i in enumerate(rows):
        m = masks[i]
        assert m is not None
        _bottom_contact(f, m, cs, out, k)
        bound = np.inf
        if transparent[i] and np.isfinite(out.r_far[k]):
            bound = out.r_far[k] * (1 + gs.contact_tol_rel) + gs.contact_tol_m
        out.r_depth[k], out.px[k], out.n_valid[k], out.area[k] = _read_one(
            f, m, rf, rz, s, bound, drop_floor=bool(floor_ok[i]))
    return out


def _bottom_contact(f: Frame, m: np.ndarray, cs: ContactSettings, out: MaskRead, k: int) -> None:
    """The floor contacts of the mask's columns at their lowest pixel (into row k of `out`)."""
    cols = np.flatnonzero(m.any(axis=0))
    low = m.shape[0] - 1 - np.argmax(m[::-1, cols], axis=0)  # each column's lowest mask row
    boxes = np.column_stack([cols, low, cols + 1, low + 1]).astype(float)
    c = floor_contact(Frame(boxes, Classes([""] * len(cols)), f.depth, f.intr, f.mount,
                            np.ones(len(cols), bool)), cs)
    ok = np.flatnonzero(c.contact_ok)
    if len(ok):
        j = ok[int(np.argmin(c.r_floor[ok]))]
        out.r_contact[k], out.base[k], out.r_far[k] = c.r_floor[j], c.base[j], float(np.max(c.r_floor[ok]))
    if c.cut.any():
        out.cut[k] = True
        out.r_cut[k] = float(np.nanmin(c.r3[0][c.cut]))


def _read_one(f: Frame, m: np.ndarray, rf: np.ndarray, rz: np.ndarray, s: MaskSettings, bound: float,
              drop_floor: bool) -> tuple[float, int, float, float]:
    """One mask's (range, flat pixel, valid pixels, area)."""
    import cv2

    ys, xs = np.nonzero(m)
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    area = float(len(ys))
    mc = m[y0:y1, x0:x1]
    rng = f.depth[y0:y1, x0:x1] * rf[y0:y1, x0:x1]
    with np.errstate(invalid="ignore"):
        hgt = f.mount.height + rng * rz[y0:y1, x0:x1]
        floor = np.abs(hgt) <= s.floor_height_m + s.floor_height_rel * rng
        ret = np.isfinite(rng) & (rng <= bound)
    need = max(s.min_valid_pixels, s.min_valid_fraction * area)
    use = mc
    if s.mask_erode_px > 0:
        er = cv2.erode(np.pad(mc, 1).astype(np.uint8), np.ones((3, 3), np.uint8),
                       iterations=s.mask_erode_px)[1:-1, 1:-1].astype(bool)
        if er.sum() >= need:  # (a mask too thin to erode is read whole)
            use = er
    ok = use & ret & ~floor if drop_floor else use & ret
    if ok.sum() < need:  # an object lying on the floor: keep its floor pixels
        ok = use & ret
    n = float(ok.sum())
    if n < need:
        return np.nan, -1, n, area
    if s.mask_smooth_px > 1:
        win = (s.mask_smooth_px, s.mask_smooth_px)
        val = np.where(ok, rng, 0).astype(np.float64)
        tot = cv2.boxFilter(val, -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
        cnt = cv2.boxFilter(ok.astype(np.float64), -1, win, normalize=False, borderType=cv2.BORDER_CONSTANT)
        sm = tot / np.maximum(cnt, 1.0)
    else:
        sm = rng.astype(np.float64)
    vy, vx = np.nonzero(ok)
    vals = sm[vy, vx]
    j = int(np.floor(s.mask_q / 100.0 * (len(vals) - 1)))
    k = int(np.argpartition(vals, j)[j])
    if s.mask_centre:
        # where on the object: the centre of the pixels read this near (on a broad surface the
        # nearest pixel under noise is anywhere within sqrt(2 * range * noise) of the true one)
        near = vals <= vals[k]
        cu, cv = float(vx[near].mean()), float(vy[near].mean())
        k = int(np.argmin((vx - cu) ** 2 + (vy - cv) ** 2 + np.where(near, 0.0, 1e12)))
    return float(vals[k]), int((y0 + vy[k]) * f.intr.width + x0 + vx[k]), n, area


def overlay_masks(f: Frame, c: FloorContact, r: Reading, v: Verdict, mr: MaskRead, transparent: np.ndarray,
                  s: MaskSettings) -> Reading:
    """The box path's reading and verdict with the masked rows replaced by the mask's (in
    place; the returned Reading is `r` with its read pixels set). Depth where the mask holds
    enough valid pixels. Glass: its pane, invisible to depth, reaches its floor line, so the
    nearer of its opaque parts' depth (read within the bound) and the floor contact at the
    mask's bottom is its nearest point: the contact where it is nearer or the depth too thin;
    glass cut by the image's bottom border is nearer than the floor at that border, so depth
    beyond it is the room behind: no distance. `c` takes the mask's contact on those rows."""
    rows = mr.rows
    glass = transparent[rows]
    need = np.maximum(s.min_valid_pixels, s.min_valid_fraction * mr.area)
    enough = (mr.n_valid >= need) & np.isfinite(mr.r_depth) & f.inside[rows]
    has_contact = np.isfinite(mr.r_contact)
    with np.errstate(invalid="ignore"):
        contact_nearer = has_contact & ~(mr.r_depth <= mr.r_contact)
        past_cut = ~(mr.r_depth <= mr.r_cut * s.glass_ratio + s.glass_margin_m)
    use_floor = glass & has_contact & (contact_nearer | ~enough) & f.inside[rows]
    unusable = glass & ~has_contact & mr.cut & (past_cut | ~enough)
    use_depth = enough & ~use_floor & ~unusable
    method = np.where(use_depth, METHOD_DEPTH, np.where(use_floor, METHOD_FLOOR, METHOD_NONE)).astype(object)
    reason = np.full(len(rows), "", dtype=object)
    reason[use_floor & enough] = ("glass: the floor contact at its mask's bottom is nearer than the "
                                  "depth of its opaque parts (the pane reaches the floor there)")
    reason[use_floor & ~enough] = "too few valid depth pixels in the glass's mask; floor contact used"
    reason[unusable] = ("the glass's mask reads through it and it is cut by the image's bottom "
                        "border: its floor contact is below the image (nearer than any floor in view)")
    few = ~use_depth & ~use_floor & ~unusable
    reason[few] = np.array([f"too few valid depth pixels in the mask ({a:.0f} < {b:.0f})"
                            for a, b in zip(mr.n_valid[few], need[few], strict=True)], dtype=object)
    reason[~f.inside[rows]] = "box lies outside the image"

    v.method[rows], v.reason[rows] = method, reason
    v.use_depth[rows], v.use_floor[rows], v.enough[rows] = use_depth, use_floor, enough
    v.valid_px[rows] = mr.n_valid
    v.valid_share[rows] = mr.n_valid / np.maximum(mr.area, 1.0)
    c.base[rows[use_floor]] = mr.base[use_floor]
    c.r_floor[rows] = mr.r_contact
    n = f.n
    px = r.refined_px if r.refined_px is not None else (r.flat[np.arange(n), r.pick] if n else np.zeros(0, np.intp))
    r.refined_px = np.array(px, dtype=np.intp, copy=True)
    r.refined_px[rows] = np.where(mr.px >= 0, mr.px, 0)
    r.r_depth = np.array(r.r_depth, dtype=np.float64, copy=True)
    r.r_depth[rows] = mr.r_depth
    return r
