"""What the estimator hands back: per-box arrays (`DistanceResult`) that the distance job
writes row by row, the tracker and the hazard map read as map-frame points, and the fits read
whole; and the zones (red / yellow / green) from the clearance between the robot's footprint
edge and the hazard point on the floor plane, the one figure an operator acts on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.camera import Pose2D
from inference.distance.common import METHOD_NONE, DistanceError

ZONE_RED, ZONE_YELLOW, ZONE_GREEN, ZONE_UNKNOWN = "red", "yellow", "green", "unknown"


@dataclass(frozen=True)
class ZoneSettings:
    """Clearance thresholds in metres from the robot footprint edge (as in Jia et al.,
    "Context-Aware Multi-Level Information Fusion": 0.5 m, 1 m)."""

    red_m: float = 0.5
    yellow_m: float = 1.0
    footprint_radius_m: float = 0.3

    def __post_init__(self) -> None:
        if not (0 <= self.red_m <= self.yellow_m):
            raise DistanceError(f"zones need 0 <= red_m <= yellow_m, got {self.red_m}, {self.yellow_m}")
        if self.footprint_radius_m < 0:
            raise DistanceError(f"footprint_radius_m must be >= 0, got {self.footprint_radius_m}")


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
