"""Tracked hazards as keep-out discs in the cost grid, rebuilt every frame.

A hazard's keep-out radius is its own size plus a danger margin that grows with its class (a
staircase's edge is worse than a chair's). The robot's centre may not enter the disc grown by the
robot radius (INSCRIBED cost, blocked for A*); beyond it the cost decays like the inflation layer,
so paths keep a little more distance than they must. Per frame only the windows around the
hazards are written, on a copy of the static costs: cost is O(hazards * disc area), not O(map).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.costmap import INSCRIBED
from maps.errors import PlanningError
from maps.grid import OccupancyGrid

# keep-out margins in metres per class (Jia et al.'s classes; sim/objects.CLASSES names)
DEFAULT_DANGER_RADIUS: dict[str, float] = {
    "staircase": 1.0,
    "escalator": 1.0,
    "moving_walkway": 0.8,
    "person": 0.6,
    "elevator": 0.5,
    "glass_door": 0.4,
    "display_cabinet": 0.4,
    "furniture": 0.2,
}


@dataclass(frozen=True)
class Hazard:
    """A hazard in the map frame: class, centre (m), own radius (m, 0 for a point track)."""

    class_name: str
    x: float
    y: float
    radius: float = 0.0


def as_hazard(item: Any) -> Hazard:
    """Accept a Hazard, a (class, x, y[, radius]) tuple, a dict, or a track-like object
    (`class_name`, `x`, `y` attributes, as inference.tracking.Track)."""
    if isinstance(item, Hazard):
        return item
    if isinstance(item, Mapping):
        return Hazard(str(item["class_name"]), float(item["x"]), float(item["y"]), float(item.get("radius", 0.0)))
    if isinstance(item, (tuple, list)):
        if len(item) not in (3, 4):
            raise PlanningError(f"hazard {item!r}: expected (class_name, x, y[, radius])")
        return Hazard(str(item[0]), float(item[1]), float(item[2]), float(item[3]) if len(item) == 4 else 0.0)
    if hasattr(item, "class_name") and hasattr(item, "x") and hasattr(item, "y"):
        return Hazard(str(item.class_name), float(item.x), float(item.y), float(getattr(item, "radius", 0.0) or 0.0))
    raise PlanningError(f"hazard {item!r}: not a (class_name, x, y[, radius]) tuple or track")


def as_hazards(items: Iterable[Any]) -> list[Hazard]:
    return [as_hazard(h) for h in items]


class HazardLayer:
    """Keep-out discs over a static cost grid; `update` once per frame with the current hazards.

    danger_radius_by_class (m): margin added to each hazard's own radius; classes not named get
    `default_radius`. robot_radius (m): grows the blocked disc so A* plans for the robot's centre.
    falloff (m) and cost_scaling_factor (1/m): the decaying band beyond the blocked disc.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        danger_radius_by_class: Mapping[str, float] | None = None,
        *,
        base_costs: np.ndarray | None = None,
        default_radius: float = 0.5,
        robot_radius: float = 0.2,
        falloff: float = 0.4,
        cost_scaling_factor: float = 3.0,
    ) -> None:
        self.grid = grid
        self.danger = dict(DEFAULT_DANGER_RADIUS if danger_radius_by_class is None else danger_radius_by_class)
        self.default_radius = float(default_radius)
        self.robot_radius = float(robot_radius)
        self.falloff = float(falloff)
        self.cost_scaling_factor = float(cost_scaling_factor)
        if base_costs is None:
            base_costs = np.zeros(grid.data.shape, np.uint8)
        if base_costs.shape != grid.data.shape:
            raise PlanningError(f"HazardLayer: base_costs shape {base_costs.shape} != grid {grid.data.shape}")
        self.base_costs = np.asarray(base_costs, np.uint8)
        self.hazards: list[Hazard] = []
        self.costs = self.base_costs.copy()

    def keep_out_radius(self, h: Hazard) -> float:
        """Metres from the hazard centre that the robot's footprint must not enter."""
        return h.radius + self.danger.get(h.class_name, self.default_radius)

    def update(self, hazards: Iterable[Any], extra_margin: float = 0.0) -> np.ndarray:
        """This frame's costs: static costs with every hazard's disc stamped in (max of both).
        extra_margin (m) grows every disc, e.g. to replan well around a hazard in the yellow zone."""
        self.hazards = as_hazards(hazards)
        costs = self.base_costs.copy()
        g = self.grid
        res = g.resolution
        ox, oy, yaw = g.origin
        c, sn = np.cos(yaw), np.sin(yaw)
        for h in self.hazards:
            blocked = self.keep_out_radius(h) + self.robot_radius + extra_margin
            outer = blocked + self.falloff
            # the hazard in fractional cell units of the grid frame (distances are rotation-free)
            gx, gy = c * (h.x - ox) + sn * (h.y - oy), -sn * (h.x - ox) + c * (h.y - oy)
            col_f, row_f = gx / res - 0.5, gy / res - 0.5
            k = outer / res + 1.0
            rlo, rhi = max(int(np.floor(row_f - k)), 0), min(int(np.ceil(row_f + k)) + 1, g.height)
            clo, chi = max(int(np.floor(col_f - k)), 0), min(int(np.ceil(col_f + k)) + 1, g.width)
            if rlo >= rhi or clo >= chi:
                continue  # off the map
            dr = (np.arange(rlo, rhi, dtype=np.float32) - np.float32(row_f))[:, None]
            dc = (np.arange(clo, chi, dtype=np.float32) - np.float32(col_f))[None, :]
            d = np.sqrt(dr * dr + dc * dc) * np.float32(res)
            band = np.floor((INSCRIBED - 1) * np.exp(np.float32(-self.cost_scaling_factor) * (d - np.float32(blocked))))
            band[d > outer] = 0
            band[d <= blocked] = INSCRIBED
            win = costs[rlo:rhi, clo:chi]
            np.maximum(win, band.astype(np.uint8), out=win)
        self.costs = costs
        return costs

    def clearance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Metres from points to the nearest keep-out disc's edge (negative inside; inf if none)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        out = np.full(np.broadcast(x, y).shape, np.inf)
        for h in self.hazards:
            out = np.minimum(out, np.hypot(x - h.x, y - h.y) - self.keep_out_radius(h))
        return out
