"""Short-lived obstacles seen by the camera (the stixels' floor-obstacle points) in the costmap.

The static map only knows walls. A box on the floor, a trolley or a fallen sign that the
stixels see is on no map and has no detector class, so without this layer the planner drives
into it. Like nav2's obstacle layer with decay (the spatio-temporal voxel layer's idea), each
observed point marks its grid cell with the time it was seen; a cell that is not re-observed
for `decay_s` seconds is cleared, so a person who stood there and left, or a false stixel, does
not block the route for ever. Marked cells are inflated like the static map: the robot's
centre may not come within `robot_radius` of one (INSCRIBED, blocked for A*), and beyond that
the cost decays exponentially over `falloff`, scaled by how fresh the observation is, so an
old sighting steers less than a new one but still blocks until it expires.
"""

from __future__ import annotations

import numpy as np

from maps.costmap import INSCRIBED
from maps.errors import PlanningError
from maps.grid import OccupancyGrid


class ObstacleMemory:
    """Observed obstacle cells with their last-seen time; `observe` once per frame."""

    def __init__(self, grid: OccupancyGrid, *, robot_radius: float = 0.2, decay_s: float = 3.0,
                 falloff: float = 0.3, cost_scaling_factor: float = 3.0) -> None:
        if decay_s <= 0 or robot_radius < 0 or falloff < 0:
            raise PlanningError(f"ObstacleMemory: need decay_s > 0, robot_radius >= 0, falloff >= 0;"
                                f" got {decay_s}, {robot_radius}, {falloff}")
        self.grid = grid
        self.robot_radius = float(robot_radius)
        self.decay_s = float(decay_s)
        self.falloff = float(falloff)
        self.cost_scaling_factor = float(cost_scaling_factor)
        self.seen: dict[tuple[int, int], float] = {}  # (row, col) -> last time observed
        self.t = 0.0

    def observe(self, t: float, points: np.ndarray | None) -> list[tuple[int, int]]:
        """Mark the cells of this frame's points (map frame, (K, 2) or (K, 3) metres) as seen at
        `t`, then clear cells not seen for `decay_s`; returns the cells that expired now."""
        self.t = float(t)
        pts = np.asarray(points if points is not None else np.zeros((0, 2)), float)
        pts = pts.reshape(-1, pts.shape[-1] if pts.ndim > 1 else 2)[:, :2]
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts):
            r, c = self.grid.world_to_cell(pts[:, 0], pts[:, 1])
            r, c = np.asarray(r, int), np.asarray(c, int)
            inside = np.asarray(self.grid.inside(r, c), bool)
            for rr, cc in zip(r[inside].tolist(), c[inside].tolist(), strict=True):
                self.seen[(rr, cc)] = self.t
        expired = [k for k, s in self.seen.items() if self.t - s > self.decay_s]
        for k in expired:
            del self.seen[k]
        return expired

    def cells(self) -> np.ndarray:
        """(K, 2) int rows and columns of the cells currently marked."""
        return np.array(list(self.seen), int).reshape(-1, 2)

    def points(self) -> np.ndarray:
        """(K, 2) map-frame centres of the marked cells."""
        cells = self.cells()
        if len(cells) == 0:
            return np.zeros((0, 2))
        x, y = self.grid.cell_to_world(cells[:, 0], cells[:, 1])
        return np.stack([np.asarray(x, float), np.asarray(y, float)], axis=1)

    def freshness(self) -> np.ndarray:
        """Per marked cell, 1 when just seen falling to 0 at expiry (same order as `cells`)."""
        ages = np.array([self.t - s for s in self.seen.values()], float)
        return np.clip(1.0 - ages / self.decay_s, 0.0, 1.0)

    def stamp(self, costs: np.ndarray) -> np.ndarray:
        """`costs` (uint8, nav2 scale) with every marked cell inflated in (max of both), a copy.
        Only windows around the cells are written: O(cells * disc area), not O(map)."""
        out = np.array(costs, np.uint8, copy=True)
        if not self.seen:
            return out
        g = self.grid
        res = g.resolution
        # centre-to-centre, grown by half a cell: the footprint must clear the cell's edge
        blocked = self.robot_radius + res / 2
        outer = blocked + self.falloff
        k = int(np.ceil(outer / res))
        offs = np.arange(-k, k + 1)
        d = np.hypot(offs[:, None], offs[None, :]) * res
        band = (INSCRIBED - 1) * np.exp(-self.cost_scaling_factor * (d - blocked))
        band[d > outer] = 0
        for (r, c), fresh in zip(self.seen, self.freshness(), strict=True):
            disc = np.floor(band * fresh)
            disc[d <= blocked] = INSCRIBED
            rlo, clo = r - k, c - k
            r0, c0 = max(rlo, 0), max(clo, 0)
            r1, c1 = min(r + k + 1, g.height), min(c + k + 1, g.width)
            if r0 >= r1 or c0 >= c1:
                continue
            win = out[r0:r1, c0:c1]
            np.maximum(win, disc[r0 - rlo:r1 - rlo, c0 - clo:c1 - clo].astype(np.uint8), out=win)
        return out

    def clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Metres from the robot's footprint at (x, y) to the nearest marked cell's edge
        (negative = touching it; inf when nothing is marked)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        pts = self.points()
        if len(pts) == 0:
            return np.full(np.broadcast(x, y).shape, np.inf)
        d = np.hypot(x[..., None] - pts[:, 0], y[..., None] - pts[:, 1]).min(axis=-1)
        return d - self.grid.resolution / 2 - self.robot_radius
