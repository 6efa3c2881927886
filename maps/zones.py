"""Safety zones (Jia et al.): colour each path segment by how close the robot's footprint comes to
the nearest hazard there (red < 0.5 m, yellow 0.5-1 m, green beyond), and the robot's own zone as a
state with hysteresis so it does not flicker at a boundary.

Clearance is footprint edge to hazard edge: |p - h| - robot_radius - hazard radius. A segment takes
the smallest clearance over ALL its points (exact point-to-segment distance), so no point of a
segment that is closer than the red threshold to a hazard can ever be drawn yellow or green.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.errors import PlanningError
from maps.hazard_layer import as_hazards

GREEN, YELLOW, RED = 0, 1, 2
ZONE_NAMES = ("green", "yellow", "red")
ZONE_COLOURS = np.array([[0.15, 0.75, 0.25], [1.0, 0.8, 0.0], [0.9, 0.1, 0.1]], np.float32)


@dataclass(frozen=True)
class ZoneSettings:
    """red (m): clearance below which the robot must stop and turn away.
    yellow (m): clearance below which it replans around the hazard.
    robot_radius (m): the footprint is a disc of this radius.
    hysteresis (m): extra clearance needed before the state steps down to a safer zone.
    """

    red: float = 0.5
    yellow: float = 1.0
    robot_radius: float = 0.2
    hysteresis: float = 0.1

    def __post_init__(self) -> None:
        if not 0 <= self.red <= self.yellow:
            raise PlanningError(f"ZoneSettings: need 0 <= red <= yellow, got {self.red}, {self.yellow}")
        if self.hysteresis < 0 or self.robot_radius < 0:
            raise PlanningError("ZoneSettings: hysteresis and robot_radius must be >= 0")


def _hazard_array(hazards: Iterable[Any]) -> np.ndarray:
    hz = as_hazards(hazards)
    return np.array([[h.x, h.y, h.radius] for h in hz], float).reshape(-1, 3)


def point_clearance(points: np.ndarray, hazards: Iterable[Any], robot_radius: float = 0.2) -> np.ndarray:
    """(N,) metres from the footprint at each point to the nearest hazard's edge (inf if none)."""
    p = np.asarray(points, float).reshape(-1, 2)
    hz = _hazard_array(hazards)
    if len(hz) == 0:
        return np.full(len(p), np.inf)
    d = np.hypot(p[:, None, 0] - hz[:, 0], p[:, None, 1] - hz[:, 1]) - hz[:, 2]
    return d.min(axis=1) - robot_radius


def segment_clearance(a: np.ndarray, b: np.ndarray, hazards: Iterable[Any], robot_radius: float = 0.2) -> np.ndarray:
    """(N,) the smallest footprint clearance over every point of each segment a[i]-b[i]."""
    a, b = np.asarray(a, float).reshape(-1, 2), np.asarray(b, float).reshape(-1, 2)
    hz = _hazard_array(hazards)
    if len(hz) == 0:
        return np.full(len(a), np.inf)
    ab = b - a
    L2 = (ab**2).sum(axis=1)[:, None]
    ap = hz[None, :, :2] - a[:, None, :]
    t = np.where(L2 > 0, (ap * ab[:, None, :]).sum(axis=2) / np.where(L2 > 0, L2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = a[:, None, :] + t[..., None] * ab[:, None, :]
    d = np.hypot(*(closest - hz[None, :, :2]).transpose(2, 0, 1)) - hz[:, 2]
    return d.min(axis=1) - robot_radius


def zone_of(clearance: np.ndarray, settings: ZoneSettings = ZoneSettings()) -> np.ndarray:  # noqa: B008
    c = np.asarray(clearance, float)
    return np.where(c < settings.red, RED, np.where(c < settings.yellow, YELLOW, GREEN)).astype(np.int8)


@dataclass(frozen=True)
class ColouredPath:
    """What the UI draws: segments (N, 2, 3) world points (z = `z`), colours (N, 3) RGB in [0, 1],
    zones (N,) GREEN/YELLOW/RED codes, clearance (N,) metres."""

    segments: np.ndarray
    colours: np.ndarray
    zones: np.ndarray
    clearance: np.ndarray


def colour_path(
    points: np.ndarray,
    hazards: Iterable[Any],
    settings: ZoneSettings = ZoneSettings(),  # noqa: B008
    z: float = 0.0,
) -> ColouredPath:
    p = np.asarray(points, float).reshape(-1, 2)
    if len(p) < 2:
        empty = np.zeros((0,), float)
        return ColouredPath(np.zeros((0, 2, 3)), np.zeros((0, 3), np.float32), empty.astype(np.int8), empty)
    clear = segment_clearance(p[:-1], p[1:], hazards, settings.robot_radius)
    zones = zone_of(clear, settings)
    seg = np.zeros((len(p) - 1, 2, 3))
    seg[:, 0, :2], seg[:, 1, :2], seg[:, :, 2] = p[:-1], p[1:], z
    return ColouredPath(seg, ZONE_COLOURS[zones], zones, clear)


class ZoneTracker:
    """The robot's zone over time: a worse zone is entered at once; a better one only when the
    clearance exceeds the current zone's threshold by `hysteresis`."""

    def __init__(self, settings: ZoneSettings = ZoneSettings()) -> None:  # noqa: B008
        self.settings = settings
        self.zone = GREEN

    def update(self, clearance: float) -> int:
        s = self.settings
        raw = int(zone_of(np.array([clearance]), s)[0])
        if raw >= self.zone:
            self.zone = raw
            return self.zone
        # stepping down: judged as if the clearance were `hysteresis` smaller
        self.zone = min(self.zone, int(zone_of(np.array([clearance - s.hysteresis]), s)[0]))
        return self.zone

    @property
    def name(self) -> str:
        return ZONE_NAMES[self.zone]
