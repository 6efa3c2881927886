"""Safe distance of detected hazards from the aligned depth image (seed 000's safe-distance
function), with a floor-plane fallback for glass.

Per box (default statistic "contact"): depth is read on a fixed grid of samples over the box,
each sample turned into its horizontal range from the camera and its height above the floor;
floor-height samples are dropped (floor seen between legs or beside a thin object is not the
object). The bottom edge's floor contact bounds the object: an object standing on the floor is
nowhere beyond the point where the ray through its lowest pixel meets the floor, so farther
samples are background. The rest is split into depth layers; the object is the FARTHEST layer
holding a good share of the samples (an occluder or clutter in the box is in front of the
object, never behind it), and a low percentile inside that layer, after averaging each of its
samples with its same-layer grid neighbours (sensor noise grows with z^2), is its near part.
A layer that continues below the box's lower edge is something standing in front of the
object (the box outlines the object's pixels; below an object on the floor is floor): it is
set aside, and so is each layer taken instead that does the same; when all of them do, the
object is hidden and gets no distance. Unless what continues below is the top the object
stands on (a desk, a table, a shelf): followed down the image, an occluder standing in front
goes down toward the floor, while a top clearly above the floor stays at its height until
its front edge (or its range falls as a horizontal surface's does), and the box holds
something rising above it; such samples are not counted and the layers are chosen again. The pixel the near part came from, at that range,
gives the 3D position and the bearing (not the box centre: for a wide object seen obliquely
that can be a metre off its near part). The floor contact is taken at the box's lower edge (v = y2 - 0.5 for pixel rows y1 .. y2 - 1).
Where the layer taken lies far in front of the floor contact and the box holds a surface at
the contact itself, that surface (the object's base, seen below an occluder that does not
reach the floor) is taken instead. The near part is then re-read densely around its pixel
(every pixel of that sample's grid cell in the layer, each averaged with its same-layer 5 x 5
neighbours, the nearest taken): the grid alone misses a large box's nearest pixels.
Before that re-read, a learned scorer looks at every depth layer of the box once more (its
share and place in the box, its range against the floor contact, whether it continues past
the box's top, sides or bottom, whether the rules chose it; `score_layers`) and takes the
best-scoring one where that is not the rules' choice: a heavily occluded box can hold a
background layer within a far floor contact, or an occluder filling most of it, which no
fixed rule told from the object. Its 31 weights (LAYER_SCORER_WEIGHTS) are fitted to the
whole estimator's squared position error on ten seeds' synthetic frames.

Optionally (`refuse_unreliable`, off by default) a reading the refusal predictor expects to
be more than 1 m^2 off gets no distance, with the reason: a log-linear model of the squared
error (REFUSAL_WEIGHTS, fitted on the same seeds) over what the estimator saw, i.e. the
scorer's softmax over the candidate layers (probability of the layer read, margin, entropy,
the candidates' spread in range), the valid share, the depth against the floor contact, the
box's size and place and its class. On held-out seeds it catches half the gross misses, but
three of four readings it refuses were fine, so it is not on by default (see the README).

An object beyond the depth sensor's reach returns nothing; what depth its box holds is
something nearer. No distance is given, with that reason, when the box's floor contact is
past the reach and the box mostly without return, when the contact is at the reach, the box
mostly without return and its depth well in front of the contact (an occluder), or when the
box lies above the horizon and hardly any of it has a return. Boxes cut by the image's
bottom border have no contact to check: the nearest large layer is taken. The older
statistics ("percentile", "median", "layer") read only the box's centred inner region.
Fewer valid pixels than a minimum gives no distance and says why; a number is never made up.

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

from inference.camera import CameraMount, Intrinsics, Pose2D, floor_points, mount_frame, pixel_rays
from inference.depth_layers import (
    LAYER_FEATURES,
    contact_samples,
    layer_near_part,
    nearest_layer,
    object_layer,
    refine_near_part,
    robust_with_index,
    score_layers,
    support_below,
    window_stats,
)
from inference.distance_refusal import (
    REFUSAL_FEATURES,
    REFUSAL_WEIGHTS,
    predicted_sq_error,
    refusal_features,
)
from labeling.errors import HazardnavError

TRANSPARENT_CLASSES: tuple[str, ...] = ("glass_door", "display_cabinet")
# hazards that lie along the floor away from the camera: they start at their box's bottom
FLOOR_EXTENDED_CLASSES: tuple[str, ...] = ("staircase", "escalator", "moving_walkway")

METHOD_DEPTH = "depth"
METHOD_FLOOR = "floor_plane"
METHOD_NONE = "none"

ZONE_RED, ZONE_YELLOW, ZONE_GREEN, ZONE_UNKNOWN = "red", "yellow", "green", "unknown"

# The learned layer scorer's weights, one per inference.depth_layers.LAYER_FEATURES name, fitted
# by app.experiments.distance.fit_layer_scorer on the synthetic frames of `experiment distance
# --seed` 0, 1, 2, 4, 5, 6, 8, 9, 10 and 11 (seeds 3, 7 and 12 held out):
# `hazardnav experiment distance-fit STORE0 STORE1 ... STORE11` prints them.
LAYER_SCORER_WEIGHTS: tuple[float, ...] = (
    2.2879, 3.1089, -4.2596, 0.4053, -6.2143, -1.2720, 2.2497, -0.2301, 3.4520, 0.5122,
    2.3913, -0.2405, -1.0628, -0.8557, 1.1983, -3.3674, -1.5300, -0.5411, 5.2336, 1.5905,
    -0.2766, -1.4031, -1.1853, -0.8501, -3.1599, 2.0681, -2.2997, 2.2626, 2.5624, -2.6986,
    2.2785,
)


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
    statistic: "contact" (default; see the module docstring: floor-contact bound, farthest
        large depth layer, contact_q-th percentile inside it, over contact_region of the box:
        (width, height) fractions, centred horizontally, from the bottom edge up),
        "percentile" (the near surface; robust to background leaking in), "median", or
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
    contact_tol_rel / contact_tol_m: slack of the floor-contact bound (depth noise, box jitter).
    contact_layer_fraction: share of the samples a layer needs to be the object when a floor
        contact bounds the box, and for the nearest layer of a box cut by the image's bottom
        border (layer_fraction otherwise): behind an occluder, within the bound, a small
        layer is still the object's visible part.
    beyond_layer_fraction: the same where no sample lies within the bound (the nearest layer
        holding this share is taken): the object's opaque near part then lies just past the
        contact (glass railings and panes reach lower than the opaque parts and set the box's
        bottom), and is often a small part of a box full of background.
    smooth_q: with the contact statistic, the distance is this percentile of the chosen
        layer's samples after averaging each with its same-layer 3 x 3 grid neighbours (see
        `layer_near_part`: the near part read through the sensor noise); None: contact_q of
        the raw samples.
    floor_height_m / floor_height_rel: samples this close to the floor plane (plus a share of
        their range, for noise) are floor, not the object.
    glass_ratio, glass_margin_m: depth reads "through the glass" when it exceeds
        floor_contact_depth * glass_ratio + glass_margin_m (contact statistic: when every
        sample lies beyond the contact bound), and is an occluder in front of the glass when it
        is nearer than floor_contact / glass_ratio - glass_margin_m.
    min_bottom_margin_px: a box whose bottom edge is within this many pixels of the image's
        bottom is cut off there, so its bottom edge is not the floor contact.
    depth_max_m: the depth sensor's reach (inference.depth's default range). A box whose
        bottom edge meets the floor beyond it shows an object depth cannot see: whatever depth
        the box holds is something nearer, and no distance is given, with that reason. (Its
        floor contact would be a number, but one pixel of box error is ~0.4 m of floor out
        there: in the tracking experiment such far positions tripled the identity switches.)
        Only when most of the box has no return, as the object's own pixels then have none: a
        box full of depth is an object whose base something else hides.
    reach_empty_fraction / overhead_classes: also no distance ("beyond reach") when the
        floor contact's optical depth is at the reach, less than this share of the box has
        a return, and the depth there is well in front of the contact (nearer than
        floor_contact / glass_ratio - glass_margin_m): for an object standing on the floor
        that depth is an occluder in front of it. Not for overhead_classes, whose near part
        can be above a far floor contact (an escalator's underside).
    above_empty_fraction: a box whose bottom edge is above the horizon (no floor contact) and
        of which less than this share has a return gives no distance (non-glass classes): the
        box outlines the object's own pixels, and those gave no return, so the depth there is
        something else (in the simulated frames: occluders in front of objects 11-18 m away).
    spill_fraction / spill_rows_px: contact statistic, boxes on the floor or above the
        horizon (not glass): a row of grid samples `spill_rows_px` below the box's lower edge
        is read; when more than spill_fraction of it is non-floor depth within the chosen
        layer's range, that layer continues past the box, so it is something in front of the
        object (the box outlines the object; below an object standing on the floor there is
        floor), and the next layer is taken. A narrow occluder (a pole, a person's legs)
        crosses only a small share of a wide box's lower edge: more than 2 of 16 samples.
    spill_rounds: how many more times the layer taken instead is tested the same way (a
        second occluder standing in front, e.g. a person before a pillar, is set aside too);
        when every layer continues below the box the object is hidden: no distance. (Without
        it a second occluder's depth was the distance of escalators 12 m away, read at 3-4 m.)
    floor_contact_classes: hazards whose near part IS their floor contact (an elevator's
        doors stand flush on the floor, a moving walkway's belt lies on it): depth in the box
        well in front of the contact (as for glass: nearer than floor_contact / glass_ratio -
        glass_margin_m) is an occluder, and the floor contact is used, method "floor_plane".
        (Furniture overhangs, people reach out, staircases' railings and escalators rise
        above a far contact, so for them nearer depth can be their own.)
    floor_max_m_per_px: the floor fallback is used only where one pixel of bottom-edge error
        moves the contact by at most this much (about 12 m ahead for a 0.6 m high camera):
        nearer the horizon the contact is not a measurement (a box 3 px off reads 100 m).
    contact_min_samples: contact statistic, boxes on the floor (not glass, not overhead_classes):
        when the layer taken lies well in front of the floor contact (nearer than floor_contact
        / glass_ratio - glass_margin_m) and at least this many non-floor samples lie AT the
        contact (from the nearest of the bottom edge's contacts, less the contact tolerance,
        to the bound), those are the object's base and the layer they form is taken: an
        object standing on the floor is at its floor contact, and what hangs far in front of
        it without reaching the floor (a sign, a table top, a railing) is an occluder. (Such a
        base seen below an occluder is often under contact_layer_fraction of the box.) 0: off.
    support_min_height_m / support_drop_m / support_rise_m / support_gap_px / support_max_px:
        contact statistic, boxes the spill test leaves hidden whose lower edge is below the
        horizon (a top is seen only from above it): the samples below the lower edge
        that are the top the object stands on are not counted (`support_below`): at least
        support_min_height_m above the floor, followed down the image (holes up to
        support_gap_px skipped, at most support_max_px rows) they never go more than
        support_drop_m lower before they end in a front edge (the range jumps farther) or
        their range falls by more than their height did plus support_drop_m (a horizontal
        top); an upright occluder standing in front goes down toward the floor. And the box
        must hold two samples at the top's range more than support_rise_m above it (a box
        showing only the top stays hidden). On a real Kinect frame a dice and a book on a desk
        got no distance without it; it changes 3 of 2069 simulated boxes (seeds 0-2: from no
        distance to within 0.42 m), whose objects stand on the floor. support_drop_m 0: off.
    refine_cells / refine_half_px / refine_max_px: contact statistic: the chosen layer's near
        part is re-read on every pixel of the grid sample it came from (a window of
        refine_cells grid cells each way, at most refine_max_px pixels): each pixel of the layer
        averaged with its same-layer neighbours in a (2 refine_half_px + 1)^2 window, the
        nearest average taken (`refine_near_part`). The 16 x 16 grid samples a 300 px box every
        19 px, so the object's nearest pixels fall between samples, and its 3 x 3 smoothing
        spans two cells of a receding surface; the 5 x 5 dense mean is the reader that came
        closest to the truth with the object's own pixels known (`experiment distance`'s
        oracle: 0.005 m^2 within the reach vs 0.048 for the grid's). 0: off.
    layer_weights / layer_candidates / ring_offset_px: contact statistic: after the rules
        above have chosen a layer, every depth layer of the box (the layer_candidates largest)
        is scored by a linear model over its features (`score_layers`: share of the box,
        place in the box, range against the floor contact, whether it continues
        ring_offset_px outside the box's top, left and right edges or below it, whether the
        rules chose it); where the best-scoring layer is another, it is taken. The rules
        alone misread heavily occluded boxes (a background layer within a far floor
        contact, an occluder filling the box); the weights (LAYER_SCORER_WEIGHTS) were fitted
        to the squared position error on ten seeds' synthetic frames
        (`hazardnav experiment distance-fit`). None: the rules' choice.
    force_layer / keep_layer_features: the fit's probes: take candidate layer k (range order)
        wherever a box has it, instead of the best-scoring one; keep every box's candidate
        features in the result (`DistanceResult.layer_features`), and each reading's refusal
        features and predicted squared error (`refusal_features`, `predicted_sq_m2`).
    refuse_unreliable / refusal_weights / refuse_sq_m2: contact statistic with the layer
        scorer: each reading's squared position error is predicted by a log-linear model
        (exp of `refusal_weights` . REFUSAL_FEATURES: the scorer's probability for the layer
        it read, its margin, the candidates' spread in range, the valid share, the box's
        geometry and class; fitted to the squared error on the scorer's training seeds by
        `hazardnav experiment distance-refusal-fit`), and with refuse_unreliable a reading
        predicted worse than refuse_sq_m2 (1 m^2: a metre of error cannot tell the zones
        apart) gets no distance, with that reason ("ambiguous layers: ..."). Off by default:
        on the 13 held-out seeds (3, 7, 12, 13-22) only 24 % of the readings it refuses are
        really more than 1 m^2 off, and it takes a distance from 7.1 % of the boxes; it does
        halve the gross misses (320 -> 160) and cut the MSE from 0.74 to 0.18 m^2 (README).
    """

    inner_fraction: float = 0.5
    statistic: str = "contact"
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
    contact_region: tuple[float, float] = (1.0, 1.0)
    contact_tol_rel: float = 0.05
    contact_tol_m: float = 0.1
    contact_q: float = 5.0
    smooth_q: float | None = 2.0
    contact_layer_fraction: float = 0.1
    beyond_layer_fraction: float = 0.05
    floor_height_m: float = 0.03
    floor_height_rel: float = 0.01
    glass_ratio: float = 1.25
    glass_margin_m: float = 0.25
    min_bottom_margin_px: float = 2.0
    floor_max_m_per_px: float = 0.5
    depth_max_m: float = 10.0
    reach_empty_fraction: float = 0.6
    floor_contact_classes: tuple[str, ...] = ("elevator", "moving_walkway")
    above_empty_fraction: float = 0.3
    spill_fraction: float = 0.15
    spill_rows_px: float = 2.0
    spill_rounds: int = 3
    overhead_classes: tuple[str, ...] = ("escalator",)
    contact_min_samples: int = 5
    support_min_height_m: float = 0.15
    support_drop_m: float = 0.1
    support_rise_m: float = 0.05
    support_gap_px: int = 2
    support_max_px: int = 48
    refine_cells: float = 0.5
    refine_half_px: int = 2
    refine_max_px: int = 6
    layer_weights: tuple[float, ...] | None = LAYER_SCORER_WEIGHTS
    layer_candidates: int = 10
    ring_offset_px: float = 3.0
    force_layer: int | None = None
    keep_layer_features: bool = False
    refuse_unreliable: bool = False
    refusal_weights: tuple[float, ...] = REFUSAL_WEIGHTS
    refuse_sq_m2: float = 1.0
    zones: ZoneSettings = field(default_factory=ZoneSettings)

    def __post_init__(self) -> None:
        if not (0 < self.inner_fraction <= 1):
            raise DistanceError(f"inner_fraction must be in (0, 1], got {self.inner_fraction}")
        if self.statistic not in ("contact", "percentile", "median", "layer"):
            raise DistanceError(
                f"statistic must be 'contact', 'percentile', 'median' or 'layer', got {self.statistic!r}")
        if not (0 <= self.percentile <= 100):
            raise DistanceError(f"percentile must be in [0, 100], got {self.percentile}")
        if self.grid < 1:
            raise DistanceError(f"grid must be >= 1, got {self.grid}")
        if self.spill_rounds < 0:
            raise DistanceError(f"spill_rounds must be >= 0, got {self.spill_rounds}")
        if self.spill_rows_px < 0:
            raise DistanceError(f"spill_rows_px must be >= 0, got {self.spill_rows_px}")
        for name in ("reach_empty_fraction", "above_empty_fraction", "beyond_layer_fraction", "spill_fraction"):
            if not (0 <= getattr(self, name) <= 1):
                raise DistanceError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.support_drop_m < 0 or self.support_rise_m < 0 or self.support_gap_px < 0 or self.support_max_px < 1:
            raise DistanceError("support_drop_m, support_rise_m and support_gap_px must be >= 0 and "
                                f"support_max_px >= 1, got {self.support_drop_m}, {self.support_rise_m}, "
                                f"{self.support_gap_px}, {self.support_max_px}")
        if self.contact_min_samples < 0:
            raise DistanceError(f"contact_min_samples must be >= 0, got {self.contact_min_samples}")
        if self.refine_cells < 0 or self.refine_half_px < 0 or self.refine_max_px < 0:
            raise DistanceError("refine_cells, refine_half_px and refine_max_px must be >= 0, got "
                                f"{self.refine_cells}, {self.refine_half_px}, {self.refine_max_px}")
        if self.layer_weights is not None and len(self.layer_weights) != len(LAYER_FEATURES):
            raise DistanceError(f"layer_weights needs {len(LAYER_FEATURES)} numbers (one per feature: "
                                f"{', '.join(LAYER_FEATURES)}), got {len(self.layer_weights)}")
        if self.layer_candidates < 1:
            raise DistanceError(f"layer_candidates must be >= 1, got {self.layer_candidates}")
        if len(self.refusal_weights) != len(REFUSAL_FEATURES):
            raise DistanceError(f"refusal_weights needs {len(REFUSAL_FEATURES)} numbers (one per feature: "
                                f"{', '.join(REFUSAL_FEATURES)}), got {len(self.refusal_weights)}")
        if self.refuse_unreliable and (self.statistic != "contact" or self.layer_weights is None):
            raise DistanceError("refuse_unreliable needs the contact statistic and the layer scorer "
                                "(its predictor reads the scorer's candidates)")
        if not self.refuse_sq_m2 > 0:
            raise DistanceError(f"refuse_sq_m2 must be > 0, got {self.refuse_sq_m2}")
        if self.smooth_q is not None and not (0 <= self.smooth_q <= 100):
            raise DistanceError(f"smooth_q must be in [0, 100] or None, got {self.smooth_q}")

    @property
    def q(self) -> float:
        return 50.0 if self.statistic == "median" else self.percentile


@dataclass
class DistanceResult:
    """Per-box results, arrays of length N (NaN / "none" where there is no distance).

    distance_m: horizontal distance (floor plane) from the camera to the hazard point.
    clearance_m: horizontal distance from the robot footprint edge to the hazard point.
    range_m: the robust horizontal range read from depth in the box, NaN when none was usable
        (kept even when the floor method overrides it or the reading is refused, to show what
        the depth said).
    floor_range_m: horizontal range of the bottom-edge floor contact, NaN when the edge is not
        on the floor (above the horizon, or cut by the image border).
    point_optical / point_base: the hazard point (N, 3) in the optical and robot base frames:
        for the depth method the pixel the near part was read at (the hazard's near part: the
        chosen percentile, re-read densely with the contact statistic), for the floor method
        the bottom edge's centre on the floor.
    bearing: angle of the hazard point in the base frame, radians CCW from straight ahead.
    method: "depth", "floor_plane" or "none"; reason: why (empty when the depth method worked).
    zone: "red", "yellow", "green" or "unknown".
    valid_pixels: distinct valid depth pixels estimated in the inner region.
    layer_features / layer_count: with settings.keep_layer_features, each box's candidate
        layers' features (N, layer_candidates, F) and how many the scorer chose among (0 where
        it did not choose: fewer than two candidates, no depth, or an occluder only).
    refusal_features / predicted_sq_m2: with keep_layer_features or refuse_unreliable, each
        box's REFUSAL_FEATURES (N, F; with keep_layer_features) and its reading's predicted
        squared position error (m^2; NaN where there was no reading to judge).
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
    layer_features: np.ndarray | None = None
    layer_count: np.ndarray | None = None
    refusal_features: np.ndarray | None = None
    predicted_sq_m2: np.ndarray | None = None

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


class _Classes:
    """The boxes' class names as small integer codes, made once per frame: a membership test
    is then one table lookup per box (about 2 us for 100 boxes, against 11 us for a set
    lookup per name and tens for np.isin on an object array)."""

    def __init__(self, classes: Sequence[str]) -> None:
        self.index: dict[str, int] = {}
        put = self.index.setdefault
        self.codes = np.array([put(c, len(self.index)) for c in classes], dtype=np.intp)

    def member(self, names: tuple[str, ...], rows: np.ndarray | None = None) -> np.ndarray:
        """Which boxes (or which of `rows`) have a class in `names`."""
        table = np.zeros(len(self.index) + 1, bool)
        for name in names:
            k = self.index.get(name)
            if k is not None:
                table[k] = True
        return table[self.codes if rows is None else self.codes[rows]]


@lru_cache(maxsize=1)
def _default_settings() -> DistanceSettings:
    """One default (frozen) settings object: building and checking it costs 50 us, a
    fortieth of a 100-box frame."""
    return DistanceSettings()


def _check_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """The boxes as an (N, 4) float array clipped to the image (a copy: the caller's array is
    left as it was); NaN, infinite or empty boxes are refused."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 4) if np.size(boxes) else np.zeros((0, 4))
    if not np.isfinite(b).all():
        raise DistanceError("boxes contain NaN or infinite coordinates")
    bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DistanceError(f"box {i} {b[i].tolist()} is empty (need x1 < x2 and y1 < y2)")
    xs, ys = b[:, 0::2], b[:, 1::2]  # views
    # (np.minimum / np.maximum: np.clip's wrapper costs more than the work at 100 boxes)
    np.minimum(np.maximum(xs, 0, out=xs), width, out=xs)
    np.minimum(np.maximum(ys, 0, out=ys), height, out=ys)
    return b


@lru_cache(maxsize=8)
def range_factor(intr: Intrinsics, mount: CameraMount) -> np.ndarray:
    """Per pixel, horizontal range per metre of optical depth (H, W) float32; cached because a
    camera's intrinsics and mount rarely change between frames."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rb = pixel_rays(intr, u, v) @ mount.rotation_base_optical().T
    return np.hypot(rb[..., 0], rb[..., 1]).astype(np.float32)


@lru_cache(maxsize=8)
def rise_factor(intr: Intrinsics, mount: CameraMount) -> np.ndarray:
    """Per pixel, height change (base z) per metre of horizontal range along its ray (H, W)
    float32, so a sample's height above the floor is camera height + range * factor."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rb = pixel_rays(intr, u, v) @ mount.rotation_base_optical().T
    return (rb[..., 2] / np.maximum(np.hypot(rb[..., 0], rb[..., 1]), 1e-9)).astype(np.float32)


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
    us, vs, area = _grid_pixels(cx, hw, cy, hh, grid, w, h)
    flat = (vs * w)[:, :, None] + us[:, None, :]  # (N, G rows, G cols) flat pixel indices
    rng = depth_m.ravel().take(flat) * range_factor(intr, mount).ravel().take(flat)
    return rng.reshape(len(boxes), grid * grid), area, flat.reshape(len(boxes), grid * grid)


def _grid_pixels(cx: np.ndarray, hw: np.ndarray, cy: np.ndarray, hh: np.ndarray, grid: int, w: int, h: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Columns (N, grid) and rows (N, grid) of the sample grid centred at (cx, cy) with half
    sizes (hw, hh), clipped to the image, and each region's area in pixels."""
    t = (np.arange(grid) + 0.5) / grid  # cell centres in [0, 1]
    us = np.minimum(np.maximum(((cx - hw)[:, None] + (2 * hw)[:, None] * t).astype(np.intp), 0), w - 1)
    vs = np.minimum(np.maximum(((cy - hh)[:, None] + (2 * hh)[:, None] * t).astype(np.intp), 0), h - 1)
    return us, vs, np.maximum(2 * hw, 1.0) * np.maximum(2 * hh, 1.0)


def _below_edge_ranges(depth_m: np.ndarray, boxes: np.ndarray, intr: Intrinsics, mount: CameraMount,
                       s: DistanceSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal ranges of a row of `s.grid` samples across each box's width,
    `s.spill_rows_px` below its lower edge (N, grid); NaN where there is no return or the
    sample is floor (an object standing on the floor has floor below it). Also the samples'
    columns (N, grid) and row (N,), where the support test follows them down."""
    h, w = depth_m.shape
    t = (np.arange(s.grid) + 0.5) / s.grid
    us = np.minimum(np.maximum((boxes[:, :1] + (boxes[:, 2:3] - boxes[:, :1]) * t).astype(np.intp), 0), w - 1)
    vs = np.minimum(np.maximum((boxes[:, 3] + s.spill_rows_px).astype(np.intp), 0), h - 1)
    # the grid read's kernel on one row of samples: the same float32 range and floor test
    _, obj, _, _, _ = contact_samples(depth_m, range_factor(intr, mount), rise_factor(intr, mount), mount.height,
                                      us, vs[:, None], s.floor_height_m, s.floor_height_rel, np.full(len(us), np.inf))
    return obj, us, vs


def _spill_layers(obj_samples: np.ndarray, obj_sorted: np.ndarray, bound: np.ndarray, far_rows: np.ndarray,
                  frac: np.ndarray, below: np.ndarray, check: np.ndarray, s: DistanceSettings
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The contact statistic's layer choice with the spill test (`object_layer`, then up to
    s.spill_rounds more rounds): each row's near-part range, its column, its layer's
    [lo, hi], and which rows hold only occluders continuing below the box (hidden)."""
    r_depth, _, pick, lo, hi, hidden = object_layer(
        obj_samples, bound, far_rows, frac, s.layer_tol_m, s.layer_tol_rel, s.contact_q,
        below, check, s.spill_fraction * s.grid, sorted_samples=obj_sorted)
    # The kernel sets aside one layer that continues below the box; the layer it takes
    # instead can be a second occluder standing in front (a person before a pillar, two
    # people), which the same reasoning rules out: set aside again, up to spill_rounds
    # times; nothing left that ends at the box's lower edge: hidden (no distance).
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


def _drop_supports(below: np.ndarray, us: np.ndarray, vs: np.ndarray, rows: np.ndarray, d: np.ndarray,
                   rf: np.ndarray, rz: np.ndarray, height: float, obj_samples: np.ndarray, flat: np.ndarray,
                   s: DistanceSettings) -> np.ndarray:
    """Which samples below each box (in the `rows` asked about) are the top the boxed object
    stands on (N, grid bool): not counted, the spill test no longer takes the object for an
    occluder, whose surface seemed to continue below the box only because the desk, table or
    shelf top it stands on meets its lower edge at its own range (`support_below`: followed
    down the image, such a top does not go down toward the floor as an upright occluder
    standing in front does, and the box holds something rising above it)."""
    return support_below(d, rf, rz, height, us, vs, rows, below, obj_samples, flat, s.floor_height_m,
                         s.floor_height_rel, s.layer_tol_m, s.layer_tol_rel, s.support_min_height_m,
                         s.support_drop_m, s.support_rise_m, s.support_gap_px, s.support_max_px)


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
    s = settings if settings is not None else _default_settings()
    d = np.asarray(depth_m, dtype=np.float32)
    if d.ndim != 2 or d.shape != (intr.height, intr.width):
        raise DistanceError(
            f"depth image shape {d.shape} does not match intrinsics {intr.height}x{intr.width}"
        )
    b = _check_boxes(boxes, intr.width, intr.height)
    n = len(b)
    if len(classes) != n:
        raise DistanceError(f"{n} boxes but {len(classes)} class names")
    cls = _Classes(classes)

    inside = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])  # empty once clipped: outside the image

    # Floor contact of the bottom edge's centre: only meaningful for boxes not cut by the border.
    # (and of its two ends, for the contact statistic's bound below)
    # Pixel (u, v) samples the ray through image point (u, v), its centre, so a box over pixel
    # rows y1 .. y2 - 1 ends at v = y2 - 0.5: the object's lower edge lies within its last
    # row, at that row's lower half in expectation (v = y2 took the floor one pixel nearer:
    # 0.3 m too near at 10 m). Its side edges likewise lie at x1 - 0.5 and x2 - 0.5.
    u_c = 0.5 * (b[:, 0] + b[:, 2]) - 0.5
    v_e = b[:, 3] - 0.5
    # (a fourth set one pixel higher: how much the contact moves per pixel of box error)
    p3 = floor_points(intr, mount, np.concatenate([u_c, b[:, 0] - 0.5, b[:, 2] - 0.5, u_c]),
                      np.concatenate([v_e, v_e, v_e, v_e - 1]))
    p_floor = p3[:n]
    on_floor = np.isfinite(p_floor[:, 2]) & (b[:, 3] < intr.height - s.min_bottom_margin_px) & inside
    rot, cam = mount_frame(mount)
    fb3 = p3 @ rot.T + cam  # mount.optical_to_base
    r3 = np.hypot(fb3[:, 0] - cam[0], fb3[:, 1] - cam[1]).reshape(4, n)
    with np.errstate(invalid="ignore"):
        # near the horizon one pixel is metres of floor: such a contact is no measurement
        contact_ok = on_floor & (np.abs(r3[3] - r3[0]) <= s.floor_max_m_per_px)
    fb = fb3[:n]
    r_floor = np.where(on_floor, r3[0], np.nan)
    transparent = cls.member(s.transparent_classes)

    layer_features = layer_count = None  # settings.keep_layer_features: the scorer's inputs
    # (the refusal predictor, inference/distance_refusal.py, reads them too)
    want_feats = s.keep_layer_features or (s.refuse_unreliable and s.statistic == "contact")
    refined_px: np.ndarray | None = None  # contact statistic: the near part's pixel, re-read densely
    beyond = np.zeros(n, bool)  # contact statistic: every valid sample lies past the floor contact
    hidden = np.zeros(n, bool)  # contact statistic: only occluders crossing the box's lower edge
    if s.statistic == "contact":
        rf, rz = range_factor(intr, mount), rise_factor(intr, mount)  # (cached per camera)
        fx, fy = s.contact_region
        w_, h_ = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
        region = np.column_stack([b[:, 0] + 0.5 * (1 - fx) * w_, b[:, 3] - fy * h_,
                                  b[:, 2] - 0.5 * (1 - fx) * w_, b[:, 3]])
        # the object's lowest pixel is somewhere on the bottom edge: bound by the farther
        # of the edge's end points' floor contacts (a wide box's ends reach farther floor)
        r_edge = np.where(on_floor, np.fmax(r_floor, np.fmax(r3[1], r3[2])), np.nan)
        bound = np.where(on_floor, r_edge * (1 + s.contact_tol_rel) + s.contact_tol_m, np.inf)
        # the grid over the region (what `sample_box_ranges` reads), in one pass; floor seen
        # inside the box (between legs, beside a thin object, through glass) is not the
        # object: its height above the floor plane gives it away (NaN in obj_samples)
        us, vs, area = _grid_pixels(0.5 * (region[:, 0] + region[:, 2]), 0.5 * (region[:, 2] - region[:, 0]),
                                    0.5 * (region[:, 1] + region[:, 3]), 0.5 * (region[:, 3] - region[:, 1]),
                                    s.grid, intr.width, intr.height)
        samples, obj_samples, flat, n_valid, n_in = contact_samples(
            d, rf, rz, mount.height, us, vs,
            s.floor_height_m, s.floor_height_rel, bound)
        beyond = on_floor & (n_valid > 0) & (n_in < np.minimum(s.min_valid_pixels, n_valid))
        # nothing at or before the contact: what the depth says, unbounded (the nearest layer)
        bound[beyond] = np.inf
        # Farthest layer where the object's base is hidden: behind the floor-contact bound, or
        # where the bottom edge is above the horizon (something nearer hides the object's
        # foot, so a nearer layer in the box is more likely that than the object). Nearest
        # layer (the safe side) where the box is cut by the image's bottom border.
        above = ~np.isfinite(p_floor[:, 2]) & inside
        far_rows = (on_floor | above) & ~beyond
        # against a floor contact a smaller layer may be the object: nothing nearer than the
        # contact bound but behind an occluder can be anything else
        # nothing within the contact bound: the object's near part lies just past it (a glass
        # railing's lower edge, a pane's, set the box's bottom a few pixels low), so again a
        # small layer, the nearest one, can be the object
        frac = np.where(on_floor & ~beyond, s.contact_layer_fraction,
                        np.where(beyond, s.beyond_layer_fraction, s.layer_fraction))
        # a box cut by the image's bottom border is near and large: its nearest layer (the
        # safe side) needs no more than a tenth of it either to be a surface of the object
        cut = inside & np.isfinite(p_floor[:, 2]) & ~on_floor
        frac = np.where(cut, s.contact_layer_fraction, frac)
        # The box outlines the object's own pixels, so its surface ends at the box's lower
        # edge (below an object on the floor is floor). A layer that continues below the box
        # belongs to something standing in front of it: the next layer is taken; none left:
        # the object is hidden (no distance).
        below, below_u, below_v = _below_edge_ranges(d, b, intr, mount, s)
        check = far_rows & ~transparent & (b[:, 3] + s.spill_rows_px < intr.height)
        # one sort of the frame's samples serves every layer split and the scorer
        obj_sorted = np.sort(obj_samples, axis=1)
        r_depth, pick, lo, hi, hidden = _spill_layers(obj_samples, obj_sorted, bound, far_rows, frac, below,
                                                      check, s)
        seen_on = hidden & on_floor  # (a top is seen only from above it: below the horizon)
        if s.support_drop_m > 0 and seen_on.any():
            # Every layer of these boxes continues below the lower edge. For an object standing
            # on a desk, a table or a shelf that is the top it stands on, met at its own range
            # at its lower edge, not something in front of it (`_drop_supports`): without the
            # top's samples below the box the layers are chosen again.
            sup = _drop_supports(below, below_u, below_v, seen_on, d, rf, rz, mount.height, obj_samples, flat, s)
            k = np.flatnonzero(sup.any(axis=1))
            if len(k):
                below[k] = np.where(sup[k], np.nan, below[k])  # (the scorer's spill features read it too)
                r_depth[k], pick[k], lo[k], hi[k], hidden[k] = _spill_layers(
                    obj_samples[k], obj_sorted[k], bound[k], far_rows[k], frac[k], below[k], check[k], s)
        if s.contact_min_samples > 0:
            # The layer taken lies far in front of the floor contact, and the box holds a
            # surface AT the contact: an object standing on the floor is at its contact, so
            # that surface is its base and what hangs in front without reaching the floor (a
            # sign, a table top, a railing) an occluder. Not for overhead classes (an
            # escalator's underside rises toward the camera above a far contact).
            with np.errstate(invalid="ignore"):
                far_in_front = hi < r_floor / s.glass_ratio - s.glass_margin_m
            k = np.flatnonzero(on_floor & ~beyond & ~transparent & ~hidden & np.isfinite(r_depth)
                               & far_in_front)
            k = k[~cls.member(s.overhead_classes, k)]
            if len(k):
                # the samples from the nearest of the bottom edge's contacts (less the
                # tolerance) to the bound are the base; they are the layer (the window is the
                # contact's tolerance wide), its near part read below like any layer's
                lo_c = np.fmin(r_floor[k], np.fmin(r3[1, k], r3[2, k])) * (1 - s.contact_tol_rel) - s.contact_tol_m
                cnt, col, vmin, vmax = window_stats(obj_samples, k, lo_c, bound[k])
                keep = cnt >= s.contact_min_samples
                k = k[keep]
                pick[k], lo[k], hi[k], r_depth[k] = col[keep], vmin[keep], vmax[keep], vmin[keep]
        if s.layer_weights is not None and n:
            # the learned choice among the box's depth layers (see layer_weights)
            flags = np.column_stack([on_floor, above, cut, transparent, cls.member(s.bottom_classes)])
            new_lo, new_hi, n_cand, feats = score_layers(
                obj_samples, below, d, rf, rz, mount.height, b, lo, hi,
                bound, r_floor, flags, np.asarray(s.layer_weights), s.grid, s.layer_tol_m, s.layer_tol_rel,
                s.floor_height_m, s.floor_height_rel, s.ring_offset_px, s.layer_candidates, want_feats,
                s.force_layer, ~hidden & np.isfinite(r_depth), sorted_samples=obj_sorted)
            chose = n_cand >= 2  # (rows not scored, occluder-only or without depth, have no candidates)
            k = np.flatnonzero(chose & np.isfinite(new_lo))
            if len(k):
                lo[k], hi[k] = new_lo[k], new_hi[k]
                r_depth[k] = lo[k]
                with np.errstate(invalid="ignore"):
                    inl = (obj_samples[k] >= lo[k, None]) & (obj_samples[k] <= hi[k, None])
                pick[k] = np.argmin(np.where(inl, obj_samples[k], np.inf), axis=1)
            if want_feats:
                layer_features, layer_count = feats, np.where(chose, n_cand, 0)
        if s.smooth_q is not None:
            r_sm, pick_sm = layer_near_part(obj_samples, lo, hi, s.grid, s.smooth_q)
            use = np.isfinite(r_sm) & np.isfinite(r_depth)
            r_depth = np.where(use, r_sm, r_depth)
            pick = np.where(use, pick_sm, pick)
        if s.refine_cells > 0 and n:
            px_pick = flat[np.arange(n), pick]
            cell_u = (b[:, 2] - b[:, 0]) / s.grid
            cell_v = (b[:, 3] - b[:, 1]) / s.grid
            ru = np.minimum(np.ceil(s.refine_cells * cell_u), s.refine_max_px).astype(np.int64)
            rv = np.minimum(np.ceil(s.refine_cells * cell_v), s.refine_max_px).astype(np.int64)
            bi = np.column_stack([np.floor(b[:, 0]), np.floor(b[:, 1]), np.ceil(b[:, 2]), np.ceil(b[:, 3])])
            r_ref, px_ref = refine_near_part(
                d, rf, rz, mount.height, px_pick, lo, hi,
                np.isfinite(r_depth), bi, ru, rv, s.refine_half_px, s.layer_tol_m, s.layer_tol_rel,
                s.floor_height_m, s.floor_height_rel)
            good = np.isfinite(r_ref) & np.isfinite(r_depth)
            r_depth = np.where(good, r_ref, r_depth)
            refined_px = np.where(good, px_ref, px_pick)
    else:
        bottom = cls.member(s.bottom_classes)
        samples, area, flat = sample_box_ranges(d, b, intr, mount, s.inner_fraction, s.grid, bottom, s.bottom_fraction)
        if s.statistic == "layer":
            r_depth, n_valid, pick = nearest_layer(samples, s.layer_fraction, s.layer_tol_m, s.layer_tol_rel)
        else:
            r_depth, n_valid, pick = robust_with_index(samples, s.q)
    g2 = s.grid * s.grid
    valid_px = n_valid / g2 * np.minimum(area, g2)  # distinct valid pixels, estimated
    min_px = np.maximum(s.min_valid_pixels, s.min_valid_fraction * np.minimum(area, g2))
    enough = (valid_px >= min_px) & inside & np.isfinite(r_depth)

    with np.errstate(invalid="ignore"):
        if s.statistic == "contact":
            through = enough & beyond
            # glass with something nearer in front of it: the pane itself gave no depth
            before = enough & on_floor & ~beyond & (r_depth < r_floor / s.glass_ratio - s.glass_margin_m)
        else:
            through = enough & on_floor & (r_depth > r_floor * s.glass_ratio + s.glass_margin_m)
            before = np.zeros(n, bool)
    with np.errstate(invalid="ignore"):
        # beyond the reach, the object's own pixels have no return: most of the box is empty
        # (a box with plenty of depth is an object seen above something hiding its base)
        past_reach = (on_floor & (n_valid < 0.5 * g2)
                      & (r_floor > s.depth_max_m * (1 + s.contact_tol_rel) + s.contact_tol_m))
        # An occluder in front of an object beyond the reach: the box is mostly without
        # return (the object's own pixels), its floor contact is at or past the reach, and
        # the depth it does hold lies well in front of that contact. An object standing
        # on the floor has its near part at its floor contact, so that depth is something
        # else; only an object whose near part can be overhead (an escalator's underside)
        # may show it.
        occluded_far = (on_floor & (n_valid < s.reach_empty_fraction * g2)
                        & (p_floor[:, 2] >= s.depth_max_m * (1 - s.contact_tol_rel))
                        & (r_depth < r_floor / s.glass_ratio - s.glass_margin_m)
                        & ~cls.member(s.overhead_classes) & ~past_reach
                        & (s.statistic == "contact"))
        # Above the horizon there is no floor contact to check against, but the box is still
        # the outline of the object's own pixels: when most of it has no return (and the
        # object is not glass) those pixels gave none, and the depth there is something
        # else, an occluder in front of an object beyond the reach (or a far one's sliver).
        unseen_above = (~np.isfinite(p_floor[:, 2]) & inside & ~transparent
                        & (n_valid < s.above_empty_fraction * g2) & (s.statistic == "contact"))
    out_of_reach = past_reach | occluded_far | unseen_above | hidden
    # an elevator's doors stand flush on the floor, a walkway's belt lies on it: their near
    # part is their floor contact, so depth well in front of it is an occluder there too (in a
    # box mostly with return: a box mostly without is the reach rules' case above)
    contact_near = cls.member(s.floor_contact_classes)
    need_floor = ((transparent & on_floor & (through | before | ~enough))
                  | (contact_near & before & (n_valid >= s.reach_empty_fraction * g2))) & ~out_of_reach
    use_floor = need_floor & contact_ok
    # depth known not to be the object (glass without a usable contact, or an object beyond
    # the sensor's reach): no number
    unusable = (need_floor & ~contact_ok) | out_of_reach
    use_depth = enough & ~use_floor & ~unusable

    method = np.full(n, METHOD_NONE, dtype=object)
    method[use_depth] = METHOD_DEPTH
    method[use_floor] = METHOD_FLOOR
    reason = np.full(n, "", dtype=object)
    reason[use_floor & through] = "depth reads through glass: farther than the floor contact"
    reason[use_floor & before & transparent] = (
        "depth in the box is an occluder in front of the glass; floor contact used")
    reason[use_floor & before & ~transparent] = (
        "depth in the box is an occluder well in front of the object's floor contact; floor contact used")
    reason[use_floor & ~through & ~before] = "too few valid depth pixels; floor contact used"
    none = ~(use_depth | use_floor)
    if np.any(none):
        # each rule's reason in turn (a later one, where it applies too, says more); the count
        # message, formatted box by box, only where none of them applies (formatting every
        # box's first cost more than the rest of this block)
        rules = (
            ((valid_px >= min_px) & ~np.isfinite(r_depth), (
                "only floor-level depth in the box: no surface of the object above the floor"
            )),
            (transparent & ~on_floor, (
                "too few valid depth pixels, and the box's bottom edge is not on the floor"
            )),
            (unusable, (
                "depth in the box is not the glass, and its floor contact is too far to measure "
                f"(one pixel moves it more than {s.floor_max_m_per_px} m)"
            )),
            (out_of_reach, (
                f"the box's floor contact is beyond the depth sensor's {s.depth_max_m:g} m reach: "
                "the depth in it is something nearer than the object"
            )),
            # (a reach rule's reason, where one applies too, says more)
            (hidden & ~past_reach, (
                "the depth in the box is an occluder (its surface continues below the box's lower edge) "
                "and nothing else in the box has a return"
            )),
            (occluded_far, (
                f"the box's floor contact is at the depth sensor's {s.depth_max_m:g} m reach and most "
                "of the box has no return: the depth in it, well in front of the contact, is an "
                "occluder; the object is beyond reach"
            )),
            (unseen_above, (
                f"the box is above the horizon (no floor contact) and less than {100 * s.above_empty_fraction:.0f} % "
                "of it has a return: the object's own pixels gave none (beyond reach), the depth in it is "
                "something else"
            )),
            (~inside, "box lies outside the image"),
        )
        ruled = np.zeros(n, bool)
        for mask, _ in rules:
            ruled |= mask
        few = np.flatnonzero(none & ~ruled)
        reason[few] = np.array(
            [f"too few valid depth pixels ({v:.0f} < {m:.0f})" for v, m in zip(valid_px[few], min_px[few], strict=True)],
            dtype=object,
        )
        for mask, text in rules:
            reason[none & mask] = text

    # Depth method: the point at the robust range on the ray of the pixel it came from, i.e.
    # the near part of the hazard (what clearance is about), not the box centre.
    px = flat[np.arange(n), pick] if n else np.zeros(0, np.intp)
    if refined_px is not None:
        px = refined_px
    rc = pixel_rays(intr, px % intr.width, px // intr.width) @ rot.T
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(use_depth, r_depth, np.nan) / np.hypot(rc[:, 0], rc[:, 1])
    p_base = cam + rc * scale[:, None]
    p_base[use_floor] = fb[use_floor]
    p_opt = (p_base - cam) @ rot  # mount.base_to_optical
    dist = np.hypot(p_base[:, 0] - cam[0], p_base[:, 1] - cam[1])
    refusal_x = pred_sq = None
    if want_feats and layer_features is not None:
        # the refusal predictor: each reading's squared position error, from what it saw
        refusal_x = refusal_features(b, intr.width, intr.height, valid_px / np.maximum(np.minimum(area, g2), 1.0),
                                     np.where(enough, r_depth, np.nan), r_floor, dist, use_floor, cls,
                                     layer_features, layer_count, np.asarray(s.layer_weights))
        read = use_depth | use_floor
        pred_sq = np.where(read, predicted_sq_error(refusal_x, s.refusal_weights), np.nan)
        if s.refuse_unreliable:
            with np.errstate(invalid="ignore"):
                refuse = np.flatnonzero(read & (pred_sq > s.refuse_sq_m2))
            if len(refuse):
                method[refuse] = METHOD_NONE
                multi = refusal_x[refuse, REFUSAL_FEATURES.index("multi")] > 0
                p_top = refusal_x[refuse, REFUSAL_FEATURES.index("p_top")]
                k_c = layer_count[refuse]
                reason[refuse] = np.array([
                    (f"ambiguous layers: predicted squared position error {e:.2g} m^2 > {s.refuse_sq_m2:g} m^2 "
                     f"(the layer read has probability {p:.2f} among {k} candidate layers)") if m else
                    (f"unreliable reading: predicted squared position error {e:.2g} m^2 > {s.refuse_sq_m2:g} m^2 "
                     "(no other depth layer in the box to weigh it against)")
                    for e, p, k, m in zip(pred_sq[refuse], p_top, k_c, multi, strict=True)], dtype=object)
                p_base[refuse] = np.nan
                p_opt[refuse] = np.nan
                dist[refuse] = np.nan
    if not s.keep_layer_features:
        layer_features = layer_count = refusal_x = None
    clearance = np.hypot(p_base[:, 0], p_base[:, 1]) - s.zones.footprint_radius_m
    bearing = np.arctan2(p_base[:, 1], p_base[:, 0])
    return DistanceResult(
        distance_m=dist, clearance_m=clearance,
        range_m=np.where(enough, r_depth, np.nan), floor_range_m=r_floor,
        point_optical=p_opt, point_base=p_base, bearing=bearing,
        method=method, reason=reason, zone=zones_for(clearance, s.zones), valid_pixels=valid_px,
        layer_features=layer_features, layer_count=layer_count,
        refusal_features=refusal_x, predicted_sq_m2=pred_sq,
    )

