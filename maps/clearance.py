"""Clearance in metres from the robot's footprint to obstacles and hazards, for continuous planners.

Grid planners read costs; RRT-Connect, DWA and the replanning rule ask "how far is this point
from trouble" many times per frame. The static part is one distance transform per map; hazards
are discs checked analytically, so moving them costs nothing to precompute.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from scipy import ndimage

from maps.grid import OccupancyGrid
from maps.hazard_layer import Hazard, as_hazards


class ClearanceField:
    """clearance(x, y) = metres between the robot's disc footprint (robot_radius) at (x, y) and the
    nearest obstacle cell edge or hazard keep-out disc; negative = collision. Off the map (and in
    unknown space when `unknown_is_obstacle`) counts as a collision."""

    def __init__(
        self,
        grid: OccupancyGrid,
        *,
        robot_radius: float = 0.0,
        occupied_threshold: int = 50,
        unknown_is_obstacle: bool = True,
        keep_out: Callable[[Hazard], float] | None = None,
    ) -> None:
        self.grid = grid
        self.robot_radius = float(robot_radius)
        blocked = grid.data >= occupied_threshold
        if unknown_is_obstacle:
            blocked |= grid.data < 0
        if blocked.any():
            # centre-to-centre distance, less half a cell: distance to the obstacle cell's edge
            d = ndimage.distance_transform_edt(~blocked, sampling=grid.resolution) - grid.resolution / 2
            self.obstacle_distance = np.where(blocked, -grid.resolution / 2, d)
        else:
            self.obstacle_distance = np.full(grid.data.shape, np.inf)
        self.keep_out = keep_out or (lambda h: h.radius)
        self.hazards: list[Hazard] = []
        self._hz = np.zeros((0, 3))

    def set_hazards(self, hazards: Iterable[Any]) -> None:
        self.hazards = as_hazards(hazards)
        self._hz = np.array([[h.x, h.y, self.keep_out(h)] for h in self.hazards], float).reshape(-1, 3)

    def obstacle_clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        d = self.grid.lookup(self.obstacle_distance, np.asarray(x, float), np.asarray(y, float), -np.inf)
        return d - self.robot_radius

    def hazard_clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        if len(self._hz) == 0:
            return np.full(np.broadcast(x, y).shape, np.inf)
        d = np.hypot(x[..., None] - self._hz[:, 0], y[..., None] - self._hz[:, 1]) - self._hz[:, 2]
        return d.min(axis=-1) - self.robot_radius

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.minimum(self.obstacle_clearance(x, y), self.hazard_clearance(x, y))

    def segment_clear(self, a: np.ndarray, b: np.ndarray, margin: float, step: float | None = None) -> bool:
        """True if every point of the segment a-b keeps `margin` metres of clearance (sampled at
        `step`, default half a cell, both ends included)."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        step = step or self.grid.resolution / 2
        n = max(2, int(np.ceil(np.hypot(*(b - a)) / step)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        p = a + t * (b - a)
        return bool((self(p[:, 0], p[:, 1]) >= margin).all())
