"""Occupancy grids: the one map type every planner, layer and exporter shares.

Array convention (as nav_msgs/OccupancyGrid): `data[row, col]`, row 0 is the LOWEST y (the
origin side); values -1 unknown, 0 free, 100 occupied (0-100 for probabilities). map_server
images store the first row at the top (highest y): file IO flips, nothing else does.
The origin is the world pose (x, y, yaw) of cell (0, 0)'s outer corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UNKNOWN, FREE, OCCUPIED = -1, 0, 100


@dataclass
class OccupancyGrid:
    data: np.ndarray  # int8 [H, W]
    resolution: float  # metres per cell
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y, yaw of cell (0, 0)

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    def world_to_cell(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World metres to integer (row, col); may fall outside the grid (check `inside`)."""
        ox, oy, yaw = self.origin
        dx, dy = np.asarray(x, float) - ox, np.asarray(y, float) - oy
        c, s = np.cos(yaw), np.sin(yaw)
        gx, gy = c * dx + s * dy, -s * dx + c * dy
        return (np.floor(gy / self.resolution).astype(int),
                np.floor(gx / self.resolution).astype(int))

    def cell_to_world(self, row: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell centres to world metres."""
        ox, oy, yaw = self.origin
        gx = (np.asarray(col, float) + 0.5) * self.resolution
        gy = (np.asarray(row, float) + 0.5) * self.resolution
        c, s = np.cos(yaw), np.sin(yaw)
        return ox + c * gx - s * gy, oy + s * gx + c * gy

    def inside(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        row, col = np.asarray(row), np.asarray(col)
        return (row >= 0) & (row < self.height) & (col >= 0) & (col < self.width)

    def occupied_mask(self, threshold: int = 50) -> np.ndarray:
        return self.data >= threshold

    def free_mask(self) -> np.ndarray:
        return (self.data >= 0) & (self.data < 50)
