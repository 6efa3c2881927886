"""Inflation costs around obstacles, as nav2's inflation layer computes them.

Costs are nav2's 8-bit scale so that a costmap we make means what a ROS operator expects:
254 lethal (an obstacle cell), 253 inscribed (the robot's centre here means a collision),
252..1 an exponential fall-off beyond the robot radius, 0 free, 255 unknown. A* does not read
these bytes directly: `to_weights` turns them into per-cell move weights (>= 1, inf = blocked).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from maps.errors import PlanningError
from maps.grid import OccupancyGrid

FREE_COST, INSCRIBED, LETHAL, NO_INFORMATION = 0, 253, 254, 255


@dataclass(frozen=True)
class InflationOptions:
    """robot_radius (m): inscribed radius, lethal for the robot's centre inside it.
    inflation_radius (m): cells farther than this from any obstacle cost 0.
    cost_scaling_factor (1/m): decay rate of the cost beyond the robot radius (nav2's name).
    occupied_threshold: grid values >= this are obstacles (0-100 scale).
    """

    robot_radius: float = 0.2
    inflation_radius: float = 0.55
    cost_scaling_factor: float = 3.0
    occupied_threshold: int = 50

    def __post_init__(self) -> None:
        if self.robot_radius < 0 or self.inflation_radius < self.robot_radius:
            raise PlanningError(
                f"InflationOptions: need 0 <= robot_radius <= inflation_radius, got "
                f"{self.robot_radius} and {self.inflation_radius}"
            )
        if self.cost_scaling_factor <= 0:
            raise PlanningError(f"InflationOptions: cost_scaling_factor must be > 0, got {self.cost_scaling_factor}")


def obstacle_distance(grid: OccupancyGrid, occupied_threshold: int = 50) -> np.ndarray:
    """Metres from each cell centre to the nearest obstacle cell centre (inf on an empty map)."""
    occ = grid.data >= occupied_threshold
    if not occ.any():
        return np.full(grid.data.shape, np.inf)
    return ndimage.distance_transform_edt(~occ, sampling=grid.resolution)


def cost_from_distance(distance: np.ndarray, options: InflationOptions, resolution: float) -> np.ndarray:
    """nav2's computeCost: lethal at 0, inscribed within the radius, then exponential decay."""
    d = np.asarray(distance, dtype=np.float64)
    factor = np.exp(-options.cost_scaling_factor * (d - options.robot_radius))
    cost = np.floor((INSCRIBED - 1) * factor)
    cost = np.where(d > options.inflation_radius, FREE_COST, cost)
    cost = np.where(d <= options.robot_radius, INSCRIBED, cost)
    cost = np.where(d < resolution * 0.5, LETHAL, cost)
    return cost.astype(np.uint8)


def inflate(grid: OccupancyGrid, options: InflationOptions | None = None) -> np.ndarray:
    """uint8 [H, W] costs (nav2 scale); unknown cells stay NO_INFORMATION and inflate nothing."""
    options = options or InflationOptions()
    cost = cost_from_distance(obstacle_distance(grid, options.occupied_threshold), options, grid.resolution)
    cost[grid.data < 0] = NO_INFORMATION
    return cost


def to_weights(costs: np.ndarray, *, cost_factor: float = 3.0, unknown_is_obstacle: bool = True) -> np.ndarray:
    """A* move weights: 1 in free space, 1 + cost_factor * cost / 252 near obstacles, inf where the
    robot would collide (inscribed or lethal) and, by default, in unknown space."""
    c = np.asarray(costs)
    w = (1.0 + cost_factor * np.minimum(c, INSCRIBED - 1) / (INSCRIBED - 1)).astype(np.float32)
    w[(c == INSCRIBED) | (c == LETHAL)] = np.inf
    w[c == NO_INFORMATION] = np.inf if unknown_is_obstacle else 1.0
    return w
