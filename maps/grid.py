"""Occupancy grids: the one map type every planner, layer and exporter shares.

Array convention (as nav_msgs/OccupancyGrid): `data[row, col]`, row 0 is the LOWEST y (the
origin side); values -1 unknown, 0 free, 100 occupied (0-100 for probabilities). map_server
images store the first row at the top (highest y): file IO flips, nothing else does.
The origin is the world pose (x, y, yaw) of cell (0, 0)'s outer corner.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from maps.errors import MapError

UNKNOWN, FREE, OCCUPIED = -1, 0, 100


@dataclass(frozen=True)
class MapMetadata:
    """What a map_server YAML said beyond geometry, kept so a saved map reads back the same way.

    `image` is the image path as resolved when loading (None for grids made in memory).
    Thresholds are occupancy probabilities in [0, 1]; mode is "trinary", "scale" or "raw".
    """

    image: Path | None = None
    mode: str = "trinary"
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    yaml_path: Path | None = None


@dataclass
class OccupancyGrid:
    data: np.ndarray  # int8 [H, W]
    resolution: float  # metres per cell
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y, yaw of cell (0, 0)
    meta: MapMetadata = field(default_factory=MapMetadata)

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        if data.ndim != 2:
            raise MapError(f"OccupancyGrid data must be 2-D [H, W], got shape {data.shape}")
        self.data = data.astype(np.int8, copy=False)
        if not self.resolution > 0:
            raise MapError(f"OccupancyGrid resolution must be > 0 m/cell, got {self.resolution}")
        self.origin = tuple(float(v) for v in self.origin)  # type: ignore[assignment]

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

    # --- helpers shared by planners, layers and the comparison --------------------------------

    def with_data(self, data: np.ndarray) -> OccupancyGrid:
        """Same geometry and metadata, other cells (for derived maps: shifted, resampled...)."""
        return replace(self, data=np.asarray(data, dtype=np.int8))

    def copy(self) -> OccupancyGrid:
        return self.with_data(self.data.copy())

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of every cell centre, each [H, W]."""
        rows, cols = np.mgrid[0 : self.height, 0 : self.width]
        return self.cell_to_world(rows, cols)

    def world_corners(self) -> np.ndarray:
        """The map rectangle's four corners in world metres, (4, 2)."""
        h, w, r = self.height, self.width, self.resolution
        gx = np.array([0.0, w * r, w * r, 0.0])
        gy = np.array([0.0, 0.0, h * r, h * r])
        ox, oy, yaw = self.origin
        c, s = np.cos(yaw), np.sin(yaw)
        return np.stack([ox + c * gx - s * gy, oy + s * gx + c * gy], axis=1)

    def world_bounds(self) -> tuple[float, float, float, float]:
        """Axis-aligned (xmin, ymin, xmax, ymax) in world metres around the whole map."""
        c = self.world_corners()
        return float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max())

    def lookup(self, values: np.ndarray, x: np.ndarray, y: np.ndarray, outside: float) -> np.ndarray:
        """Per-cell `values` [H, W] read at world points (nearest cell); `outside` off the map."""
        rows, cols = self.world_to_cell(x, y)
        ok = self.inside(rows, cols)
        out = np.full(np.shape(rows), outside, dtype=np.result_type(values.dtype, type(outside)))
        out[ok] = values[rows[ok], cols[ok]]
        return out
