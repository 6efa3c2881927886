"""The one path type every planner returns: world points in metres plus the cost it minimised."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Path:
    """points: (N, 2) world metres, start first. cost: what the planner minimised (A*: weighted
    metres; RRT: metres). cells: (N, 2) grid (row, col) for grid planners, else None."""

    points: np.ndarray
    cost: float
    cells: np.ndarray | None = field(default=None, repr=False)

    @property
    def length(self) -> float:
        """Euclidean length in metres."""
        p = np.asarray(self.points, float)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0

    @property
    def end(self) -> np.ndarray:
        return np.asarray(self.points[-1], float)

    def resampled(self, step: float) -> np.ndarray:
        """Points every `step` metres along the path (ends included), for checks and followers."""
        p = np.asarray(self.points, float)
        if len(p) < 2:
            return p.copy()
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        n = max(2, int(np.ceil(s[-1] / step)) + 1)
        t = np.linspace(0.0, s[-1], n)
        return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1)
