"""Safe distance of detected hazards from the aligned depth image (seed 000's safe-distance
function), with a floor-plane fallback for glass.

Per box: depth is read on a fixed grid of samples inside the box's inner region (edges of a box
are background), invalid returns dropped, each sample turned into its horizontal range from the
camera, and a low percentile (or the median) taken; the pixel that percentile came from, at
that range, gives the 3D position (the near part of the hazard) and the bearing. Fewer valid pixels than a
minimum gives no distance and says why; a number is never made up.

Glass (glass doors, display cabinets) is transparent to active depth sensors: the depth inside
the box is the room behind it. When the box's bottom edge touches the floor, the floor plane
(camera height and pitch) fixes where the glass stands; if the depth inside reads much farther
than that contact point, or is missing, the floor-contact distance is used, and the method says so.

Zones (red / yellow / green) come from the clearance between the robot's footprint edge and the
hazard point on the floor plane.

All of it is vectorised over boxes: a frame's boxes are one gather, one sort and a few array
operations (see `hazardnav bench distance`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from inference.camera import CameraMount, Intrinsics, Pose2D, floor_points, pixel_rays
from labeling.errors import HazardnavError

TRANSPARENT_CLASSES: tuple[str, ...] = ("glass_door", "display_cabinet")
# hazards that lie along the floor away from the camera: they start at their box's bottom
FLOOR_EXTENDED_CLASSES: tuple[str, ...] = ("staircase", "escalator", "moving_walkway")

METHOD_DEPTH = "depth"
METHOD_FLOOR = "floor_plane"
METHOD_NONE = "none"

ZONE_RED, ZONE_YELLOW, ZONE_GREEN, ZONE_UNKNOWN = "red", "yellow", "green", "unknown"


class DistanceError(HazardnavError):
    """Bad input to distance estimation (boxes, depth or settings)."""


@dataclass(frozen=True)
class ZoneSettings:
    """Clearance thresholds in metres from the robot footprint edge (seed 000: 0.5 m, 1 m)."""

    red_m: float = 0.5
    yellow_m: float = 1.0
    footprint_radius_m: float = 0.3

    def __post_init__(self) -> None:
        if not (0 <= self.red_m <= self.yellow_m):
            raise DistanceError(f"zones need 0 <= red_m <= yellow_m, got {self.red_m}, {self.yellow_m}")
        if self.footprint_radius_m < 0:
            raise DistanceError(f"footprint_radius_m must be >= 0, got {self.footprint_radius_m}")


@dataclass(frozen=True)
class DistanceSettings:
    """How depth inside a box becomes one distance.

    inner_fraction: central fraction of the box's width and height that is read (0.5 = the
        middle half each way), because box edges hold background.
    statistic: "percentile" (the near surface; robust to background leaking in), "median", or
        "layer": the nearest depth layer (samples within layer_tol of each other) that holds at
        least layer_fraction of the valid samples, read at that layer's median; small nearer
        things inside the box (clutter, a passing arm) then do not set the distance.
    percentile: which percentile of the valid samples, when statistic is "percentile".
    grid: samples per axis of the inner region (grid x grid samples per box).
    min_valid_pixels / min_valid_fraction: fewer valid distinct pixels than both -> no distance.
    transparent_classes: classes whose depth may pass through (floor fallback applies).
    bottom_classes / bottom_fraction: classes read in the bottom `bottom_fraction` of the box
        height (full inner width) instead of the centred inner region: a staircase or an
        escalator runs away from the camera, its centre is metres beyond where it begins.
    glass_ratio, glass_margin_m: depth reads "through the glass" when it exceeds
        floor_contact_depth * glass_ratio + glass_margin_m.
    min_bottom_margin_px: a box whose bottom edge is within this many pixels of the image's
        bottom is cut off there, so its bottom edge is not the floor contact.
    """

    inner_fraction: float = 0.5
    statistic: str = "percentile"
    percentile: float = 20.0
    layer_fraction: float = 0.2
    layer_tol_m: float = 0.15
    layer_tol_rel: float = 0.05
    grid: int = 16
    min_valid_pixels: int = 12
    min_valid_fraction: float = 0.05
    transparent_classes: tuple[str, ...] = TRANSPARENT_CLASSES
    bottom_classes: tuple[str, ...] = FLOOR_EXTENDED_CLASSES
    bottom_fraction: float = 0.25
    glass_ratio: float = 1.25
    glass_margin_m: float = 0.25
    min_bottom_margin_px: float = 2.0
    zones: ZoneSettings = field(default_factory=ZoneSettings)

    def __post_init__(self) -> None:
        if not (0 < self.inner_fraction <= 1):
            raise DistanceError(f"inner_fraction must be in (0, 1], got {self.inner_fraction}")
        if self.statistic not in ("percentile", "median", "layer"):
            raise DistanceError(f"statistic must be 'percentile', 'median' or 'layer', got {self.statistic!r}")
        if not (0 <= self.percentile <= 100):
            raise DistanceError(f"percentile must be in [0, 100], got {self.percentile}")
        if self.grid < 1:
            raise DistanceError(f"grid must be >= 1, got {self.grid}")

    @property
    def q(self) -> float:
        return 50.0 if self.statistic == "median" else self.percentile


@dataclass
class DistanceResult:
    """Per-box results, arrays of length N (NaN / "none" where there is no distance).

    distance_m: horizontal distance (floor plane) from the camera to the hazard point.
    clearance_m: horizontal distance from the robot footprint edge to the hazard point.
    range_m: the robust horizontal range read from depth in the box, NaN when none was usable
        (kept even when the floor method overrides it, to show what the depth said).
    floor_range_m: horizontal range of the bottom-edge floor contact, NaN when the edge is not
        on the floor (above the horizon, or cut by the image border).
    point_optical / point_base: the hazard point (N, 3) in the optical and robot base frames:
        for the depth method the pixel whose range is the chosen percentile (the hazard's near
        part), for the floor method the bottom edge's centre on the floor.
    bearing: angle of the hazard point in the base frame, radians CCW from straight ahead.
    method: "depth", "floor_plane" or "none"; reason: why (empty when the depth method worked).
    zone: "red", "yellow", "green" or "unknown".
    valid_pixels: distinct valid depth pixels estimated in the inner region.
    """

    distance_m: np.ndarray
    clearance_m: np.ndarray
    range_m: np.ndarray
    floor_range_m: np.ndarray
    point_optical: np.ndarray
    point_base: np.ndarray
    bearing: np.ndarray
    method: np.ndarray
    reason: np.ndarray
    zone: np.ndarray
    valid_pixels: np.ndarray

    def __len__(self) -> int:
        return len(self.distance_m)

    def points_map(self, pose: Pose2D | None) -> np.ndarray:
        """Hazard points (N, 3) in the map frame (base frame when the pose is unknown); NaN rows
        where there is no distance. What the tracker and the hazard map take."""
        return self.point_base.copy() if pose is None else pose.base_to_map(self.point_base)

    def row(self, i: int) -> dict:
        """One box's result as plain Python values (what the store's detection row takes)."""
        ok = self.method[i] != METHOD_NONE
        f = (lambda a: float(a)) if ok else (lambda a: None)
        return {
            "distance_m": f(self.distance_m[i]),
            "clearance_m": f(self.clearance_m[i]),
            "distance_method": str(self.method[i]),
            "distance_reason": str(self.reason[i]) or None,
            "bearing": f(self.bearing[i]),
            "zone": str(self.zone[i]),
            "point_optical": [float(x) for x in self.point_optical[i]] if ok else None,
            "point_base": [float(x) for x in self.point_base[i]] if ok else None,
        }


def zones_for(clearance_m: np.ndarray, settings: ZoneSettings | None = None) -> np.ndarray:
    """Zone names for clearances (NaN -> "unknown")."""
    s = settings or ZoneSettings()
    c = np.asarray(clearance_m, float)
    out = np.full(c.shape, ZONE_UNKNOWN, dtype=object)
    fin = np.isfinite(c)
    out[fin & (c < s.red_m)] = ZONE_RED
    out[fin & (c >= s.red_m) & (c < s.yellow_m)] = ZONE_YELLOW
    out[fin & (c >= s.yellow_m)] = ZONE_GREEN
    return out


def _check_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4) if np.size(boxes) else np.zeros((0, 4))
    if not np.all(np.isfinite(b)):
        raise DistanceError("boxes contain NaN or infinite coordinates")
    bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise DistanceError(f"box {i} {b[i].tolist()} is empty (need x1 < x2 and y1 < y2)")
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0, width)
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0, height)
    return b


@lru_cache(maxsize=8)
def range_factor(intr: Intrinsics, mount: CameraMount) -> np.ndarray:
    """Per pixel, horizontal range per metre of optical depth (H, W) float32; cached because a
    camera's intrinsics and mount rarely change between frames."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rb = pixel_rays(intr, u, v) @ mount.rotation_base_optical().T
    return np.hypot(rb[..., 0], rb[..., 1]).astype(np.float32)


def sample_box_ranges(
    depth_m: np.ndarray,
    boxes: np.ndarray,
    intr: Intrinsics,
    mount: CameraMount,
    inner_fraction: float,
    grid: int,
    bottom: np.ndarray | None = None,
    bottom_fraction: float = 0.25,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal range from the camera (metres on the floor plane) of a regular grid of depth
    samples over each box's inner region, (N, grid*grid), NaN where depth has no return; each
    inner region's area in pixels (to count distinct pixels when the grid oversamples); and
    each sample's flat pixel index (N, grid*grid). Rows where `bottom` is True are read in the
    bottom `bottom_fraction` of the box instead of the centred inner region.

    Range, not optical depth, is what the statistic is taken over: with a pitched camera the
    optical depth of an upright surface changes from its top to its bottom, its range does not.
    """
    h, w = depth_m.shape
    cx = 0.5 * (boxes[:, 0] + boxes[:, 2])
    cy = 0.5 * (boxes[:, 1] + boxes[:, 3])
    hw = 0.5 * inner_fraction * (boxes[:, 2] - boxes[:, 0])
    hh = 0.5 * inner_fraction * (boxes[:, 3] - boxes[:, 1])
    if bottom is not None and np.any(bottom):
        bh = 0.5 * bottom_fraction * (boxes[:, 3] - boxes[:, 1])
        cy = np.where(bottom, boxes[:, 3] - bh, cy)
        hh = np.where(bottom, bh, hh)
    t = (np.arange(grid) + 0.5) / grid  # cell centres in [0, 1]
    us = np.clip(((cx - hw)[:, None] + (2 * hw)[:, None] * t).astype(np.intp), 0, w - 1)
    vs = np.clip(((cy - hh)[:, None] + (2 * hh)[:, None] * t).astype(np.intp), 0, h - 1)
    flat = (vs * w)[:, :, None] + us[:, None, :]  # (N, G rows, G cols) flat pixel indices
    rng = depth_m.ravel().take(flat) * range_factor(intr, mount).ravel().take(flat)
    area = np.maximum(2 * hw, 1.0) * np.maximum(2 * hh, 1.0)
    return rng.reshape(len(boxes), grid * grid), area, flat.reshape(len(boxes), grid * grid)


def robust_depth(samples: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Row-wise q-th percentile of the finite samples (numpy's linear interpolation), and the
    number of finite samples per row. Rows without any finite sample give NaN."""
    val, n, _ = _robust_with_index(samples, q)
    return val, n


def _nearest_layer(samples: np.ndarray, fraction: float, tol_m: float, tol_rel: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: the median of the nearest run of sorted samples spanning at most
    tol_m + tol_rel * range and holding >= fraction of the row's finite samples; the count of
    finite samples; and the column of the sample returned. Vectorised: rows are offset so one
    searchsorted over the flattened array finds every window's end."""
    s = np.where(np.isfinite(samples), samples, np.inf)
    order = np.argsort(s, axis=1)
    s = np.take_along_axis(s, order, axis=1)
    n_rows, m = s.shape
    n = np.isfinite(s).sum(axis=1)
    if n_rows == 0:
        return np.zeros(0), n, np.zeros(0, np.intp)
    big = 1e6
    off = (np.arange(n_rows) * big)[:, None]
    fin = np.where(np.isfinite(s), s, big / 2)  # invalid samples sort last within their row
    flat = (fin + off).ravel()
    ends = np.searchsorted(flat, (fin + tol_m + tol_rel * fin + off).ravel(), side="right").reshape(n_rows, m)
    count = ends - (np.arange(n_rows)[:, None] * m + np.arange(m)[None, :])
    count = np.minimum(count, n[:, None] - np.arange(m)[None, :])  # never past the finite ones
    need = np.maximum(1, np.ceil(fraction * n))[:, None]
    ok = (count >= need) & (np.arange(m)[None, :] < n[:, None])
    start = np.argmax(ok, axis=1)
    rows = np.arange(n_rows)
    mid = np.minimum(start + count[rows, start] // 2, np.maximum(n - 1, 0))
    val = np.where((n > 0) & ok.any(axis=1), s[rows, mid], np.nan)
    return val, n, order[rows, mid]


def _robust_with_index(samples: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """As robust_depth, plus per row the column of the sample at (the lower side of) the
    percentile, so the caller knows which pixel the distance came from."""
    raw = np.where(np.isfinite(samples), samples, np.inf)
    s = np.sort(raw, axis=1)  # a sort and one comparison: cheaper than argsort + gather
    n = np.isfinite(s).sum(axis=1)
    pos = (q / 100.0) * np.maximum(n - 1, 0)
    lo = np.floor(pos).astype(np.intp)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    rows = np.arange(len(s))
    frac = pos - lo
    with np.errstate(invalid="ignore"):
        val = s[rows, lo] * (1 - frac) + np.where(frac > 0, s[rows, hi] * frac, 0.0)
    val = np.where(n > 0, val, np.nan)
    pick = np.argmax(raw == s[rows, lo][:, None], axis=1) if len(s) else np.zeros(0, np.intp)
    return val, n, pick


def estimate_distances(
    boxes: np.ndarray,
    classes: Sequence[str],
    depth_m: np.ndarray,
    intr: Intrinsics,
    mount: CameraMount,
    settings: DistanceSettings | None = None,
) -> DistanceResult:
    """Distance, 3D point, bearing, method and zone for each box (xyxy pixels) of one frame.

    `depth_m` is float metres with NaN = no return (see `inference.depth.to_metres`), aligned
    with the image the boxes are in.
    """
    s = settings or DistanceSettings()
    d = np.asarray(depth_m, dtype=np.float32)
    if d.ndim != 2 or d.shape != (intr.height, intr.width):
        raise DistanceError(
            f"depth image shape {d.shape} does not match intrinsics {intr.height}x{intr.width}"
        )
    b = _check_boxes(boxes, intr.width, intr.height)
    n = len(b)
    if len(classes) != n:
        raise DistanceError(f"{n} boxes but {len(classes)} class names")
    cls = np.asarray(list(classes), dtype=object)

    inside = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])  # empty once clipped: outside the image
    bottom = np.isin(cls, list(s.bottom_classes))
    samples, area, flat = sample_box_ranges(d, b, intr, mount, s.inner_fraction, s.grid, bottom, s.bottom_fraction)
    if s.statistic == "layer":
        r_depth, n_valid, pick = _nearest_layer(samples, s.layer_fraction, s.layer_tol_m, s.layer_tol_rel)
    else:
        r_depth, n_valid, pick = _robust_with_index(samples, s.q)
    g2 = s.grid * s.grid
    valid_px = n_valid / g2 * np.minimum(area, g2)  # distinct valid pixels, estimated
    min_px = np.maximum(s.min_valid_pixels, s.min_valid_fraction * np.minimum(area, g2))
    enough = (valid_px >= min_px) & inside

    # Floor contact of the bottom edge's centre: only meaningful for boxes not cut by the border.
    u_c = 0.5 * (b[:, 0] + b[:, 2])
    p_floor = floor_points(intr, mount, u_c, b[:, 3])
    on_floor = np.isfinite(p_floor[:, 2]) & (b[:, 3] < intr.height - s.min_bottom_margin_px) & inside
    cam = mount.translation()
    fb = mount.optical_to_base(p_floor)
    r_floor = np.where(on_floor, np.hypot(fb[:, 0] - cam[0], fb[:, 1] - cam[1]), np.nan)

    transparent = np.isin(cls, list(s.transparent_classes))
    with np.errstate(invalid="ignore"):
        through = enough & on_floor & (r_depth > r_floor * s.glass_ratio + s.glass_margin_m)
    use_floor = transparent & on_floor & (through | ~enough)
    use_depth = enough & ~use_floor

    method = np.full(n, METHOD_NONE, dtype=object)
    method[use_depth] = METHOD_DEPTH
    method[use_floor] = METHOD_FLOOR
    reason = np.full(n, "", dtype=object)
    reason[use_floor & through] = "depth reads through glass: farther than the floor contact"
    reason[use_floor & ~through] = "too few valid depth pixels; floor contact used"
    none = ~(use_depth | use_floor)
    if np.any(none):
        why = np.array(
            [f"too few valid depth pixels ({v:.0f} < {m:.0f})" for v, m in zip(valid_px[none], min_px[none], strict=True)],
            dtype=object,
        )
        why[transparent[none] & ~on_floor[none]] = (
            "too few valid depth pixels, and the box's bottom edge is not on the floor"
        )
        why[~inside[none]] = "box lies outside the image"
        reason[none] = why

    # Depth method: the point at the robust range on the ray of the pixel it came from, i.e.
    # the near part of the hazard (what clearance is about), not the box centre.
    px = flat[np.arange(n), pick] if n else np.zeros(0, np.intp)
    rc = pixel_rays(intr, px % intr.width, px // intr.width) @ mount.rotation_base_optical().T
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(use_depth, r_depth, np.nan) / np.hypot(rc[:, 0], rc[:, 1])
    p_base = cam + rc * scale[:, None]
    p_base[use_floor] = fb[use_floor]
    p_opt = mount.base_to_optical(p_base)
    dist = np.hypot(p_base[:, 0] - cam[0], p_base[:, 1] - cam[1])
    clearance = np.hypot(p_base[:, 0], p_base[:, 1]) - s.zones.footprint_radius_m
    bearing = np.arctan2(p_base[:, 1], p_base[:, 0])
    return DistanceResult(
        distance_m=dist, clearance_m=clearance,
        range_m=np.where(enough, r_depth, np.nan), floor_range_m=r_floor,
        point_optical=p_opt, point_base=p_base, bearing=bearing,
        method=method, reason=reason, zone=zones_for(clearance, s.zones), valid_pixels=valid_px,
    )
