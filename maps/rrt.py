"""RRT-Connect (Kuffner & LaValle 2000; Macias-Garcia et al.'s planner) in the plane.

Two trees grow from the start and the goal towards random samples and try to connect after every
step; a point is valid when its clearance (ClearanceField: obstacle cells and hazard discs) keeps
`safety_radius`. Samples come from a square of `area_size` metres around the robot (Macias-Garcia et al.'s
8 x 8 m bounded area: far objects do not matter), clipped to the map. The raw path is shortened
by random shortcuts (seeded), then a greedy pass. The same seed gives the same path.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.clearance import ClearanceField
from maps.errors import GoalInCollision, PlanningError, StartInCollision
from maps.grid import OccupancyGrid
from maps.hazard_layer import Hazard
from maps.path import Path

_TRAPPED, _ADVANCED, _REACHED = 0, 1, 2

try:  # optional: a compiled segment check with early exit (same rule as the numpy one)
    import numba

    @numba.njit(cache=True, nogil=True)
    def _segment_ok_nb(ok, ox, oy, c, s, res, hz, ax, ay, bx, by, step):  # pragma: no cover
        h, w = ok.shape
        dx, dy = bx - ax, by - ay
        n = max(2, int(np.ceil(np.hypot(dx, dy) / step)) + 1)
        for i in range(n):
            t = i / (n - 1)
            px, py = ax + t * dx, ay + t * dy
            ex, ey = px - ox, py - oy
            col = int(np.floor((c * ex + s * ey) / res))
            row = int(np.floor((c * ey - s * ex) / res))
            if row < 0 or col < 0 or row >= h or col >= w or not ok[row, col]:
                return False
            for k in range(hz.shape[0]):
                qx, qy = px - hz[k, 0], py - hz[k, 1]
                if qx * qx + qy * qy < hz[k, 2]:
                    return False
        return True

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    HAVE_NUMBA = False


@dataclass(frozen=True)
class RRTOptions:
    """safety_radius (m): clearance kept from obstacles and hazards (footprint edge to their edge).
    robot_radius (m): footprint radius (0 = point robot, as Macias-Garcia et al.).
    area_size (m): side of the square sampling area centred on the start (the robot).
    step (m): longest tree extension (OMPL's `range`).
    max_samples: samples before giving up (returns None).
    shortcut_attempts: random shortcut tries in smoothing (0 = no smoothing at all).
    check_step (m): spacing of collision checks along a segment (default: half a map cell).
    seed: RNG seed; each plan() with the same seed and inputs returns the same path.
    """

    safety_radius: float = 0.2
    robot_radius: float = 0.0
    area_size: float = 8.0
    step: float = 0.5
    max_samples: int = 20000
    shortcut_attempts: int = 150
    check_step: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.safety_radius < 0 or self.robot_radius < 0:
            raise PlanningError("RRTOptions: safety_radius and robot_radius must be >= 0")
        if self.area_size <= 0 or self.step <= 0:
            raise PlanningError(f"RRTOptions: area_size and step must be > 0, got {self.area_size}, {self.step}")


class _Tree:
    def __init__(self, root: np.ndarray, cap: int) -> None:
        self.pts = np.empty((cap, 2))
        self.parent = np.empty(cap, np.int64)
        self.pts[0], self.parent[0], self.n = root, -1, 1

    def nearest(self, q: np.ndarray) -> int:
        d = self.pts[: self.n] - q
        return int(np.argmin(np.einsum("ij,ij->i", d, d)))

    def add(self, q: np.ndarray, parent: int) -> int:
        if self.n == len(self.pts):
            self.pts = np.concatenate([self.pts, np.empty_like(self.pts)])
            self.parent = np.concatenate([self.parent, np.empty_like(self.parent)])
        self.pts[self.n], self.parent[self.n] = q, parent
        self.n += 1
        return self.n - 1

    def branch(self, i: int) -> np.ndarray:
        out = []
        while i >= 0:
            out.append(self.pts[i])
            i = int(self.parent[i])
        return np.array(out)


class RRTConnectPlanner:
    """Bidirectional RRT over a grid's obstacles plus hazard discs (`set_hazards` each frame)."""

    def __init__(
        self,
        grid: OccupancyGrid,
        options: RRTOptions | None = None,
        *,
        hazards: Iterable[Any] = (),
        keep_out: Callable[[Hazard], float] | None = None,
        unknown_is_obstacle: bool = True,
        compiled: bool = True,
    ) -> None:
        """compiled: use the numba segment check when numba is installed (same results)."""
        self.grid = grid
        self.compiled = compiled
        self.options = options or RRTOptions()
        self.field = ClearanceField(grid, robot_radius=self.options.robot_radius,
                                    unknown_is_obstacle=unknown_is_obstacle, keep_out=keep_out)
        self.check_step = self.options.check_step or grid.resolution / 2
        # the same rule as the clearance field, precomputed for the hot loop: a cell mask for the
        # static obstacles, (x, y, squared radius) rows for the hazard discs
        self._ok = self.field.obstacle_distance - self.field.robot_radius >= self.options.safety_radius
        ox, oy, yaw = grid.origin
        self._frame = (ox, oy, np.cos(yaw), np.sin(yaw), grid.resolution, grid.height, grid.width)
        self.set_hazards(hazards)

    def set_hazards(self, hazards: Iterable[Any]) -> None:
        self.field.set_hazards(hazards)
        r = self.field._hz[:, 2] + self.field.robot_radius + self.options.safety_radius
        self._hz = np.ascontiguousarray(np.stack([self.field._hz[:, 0], self.field._hz[:, 1], r * r], axis=1))

    def _valid(self, px: np.ndarray, py: np.ndarray) -> bool:
        ox, oy, c, s, res, h, w = self._frame
        dx, dy = px - ox, py - oy
        col = np.floor((c * dx + s * dy) / res).astype(np.int64)
        row = np.floor((c * dy - s * dx) / res).astype(np.int64)
        if row.min() < 0 or col.min() < 0 or row.max() >= h or col.max() >= w:
            return False
        if not self._ok[row, col].all():
            return False
        for hx, hy, r2 in self._hz:
            if ((px - hx) ** 2 + (py - hy) ** 2 < r2).any():
                return False
        return True

    def point_valid(self, p: np.ndarray) -> bool:
        return self._valid(np.array([float(p[0])]), np.array([float(p[1])]))

    def segment_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Every point of a-b (sampled every check_step, ends included) keeps the safety radius."""
        if HAVE_NUMBA and self.compiled:
            ox, oy, c, s, res, _, _ = self._frame
            return _segment_ok_nb(self._ok, ox, oy, c, s, res, self._hz, float(a[0]), float(a[1]),
                                  float(b[0]), float(b[1]), self.check_step)
        dx, dy = b[0] - a[0], b[1] - a[1]
        n = max(2, int(np.ceil(np.hypot(dx, dy) / self.check_step)) + 1)
        t = np.linspace(0.0, 1.0, n)
        return self._valid(a[0] + t * dx, a[1] + t * dy)

    def area(self, start: np.ndarray) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax): the sampling square around the robot, clipped to the map."""
        h = self.options.area_size / 2
        bx0, by0, bx1, by1 = self.grid.world_bounds()
        return max(start[0] - h, bx0), max(start[1] - h, by0), min(start[0] + h, bx1), min(start[1] + h, by1)

    def _extend(self, tree: _Tree, q: np.ndarray) -> tuple[int, int]:
        i = tree.nearest(q)
        near = tree.pts[i]
        d = q - near
        dist = float(np.hypot(d[0], d[1]))
        reached = dist <= self.options.step
        new = q if reached else near + d * (self.options.step / dist)
        if not self.segment_valid(near, new):
            return _TRAPPED, -1
        j = tree.add(new.copy(), i)
        return (_REACHED if reached else _ADVANCED), j

    def _connect(self, tree: _Tree, q: np.ndarray) -> tuple[int, int]:
        while True:
            status, j = self._extend(tree, q)
            if status != _ADVANCED:
                return status, j

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> Path | None:
        o = self.options
        s, g = np.asarray(start, float), np.asarray(goal, float)
        for name, p, err in (("start", s, StartInCollision), ("goal", g, GoalInCollision)):
            if not self.point_valid(p):
                r, c = (int(v) for v in self.grid.world_to_cell(float(p[0]), float(p[1])))
                where = f"RRT-Connect: {name} ({float(p[0]):.2f}, {float(p[1]):.2f}) m (cell row {r}, col {c})"
                if not self.grid.inside(r, c):
                    x0, y0, x1, y1 = self.grid.world_bounds()
                    raise err(f"{where} is outside the map, which spans x {x0:.2f} to {x1:.2f} m, "
                              f"y {y0:.2f} to {y1:.2f} m")
                raise err(f"{where} is within {o.safety_radius} m of an obstacle or hazard")
        x0, y0, x1, y1 = self.area(s)
        if not (x0 <= g[0] <= x1 and y0 <= g[1] <= y1):
            raise PlanningError(
                f"RRT-Connect: goal {(float(g[0]), float(g[1]))} is outside the {o.area_size} m planning area around the robot "
                f"([{x0:.2f}, {x1:.2f}] x [{y0:.2f}, {y1:.2f}])"
            )
        rng = np.random.default_rng(o.seed)
        if self.segment_valid(s, g):
            return Path(points=np.stack([s, g]), cost=float(np.hypot(*(g - s))))
        ta, tb = _Tree(s, 1024), _Tree(g, 1024)
        a_is_start = True
        lo, span = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
        for _ in range(o.max_samples):
            q = lo + rng.random(2) * span
            status, j = self._extend(ta, q)
            if status != _TRAPPED:
                status_b, jb = self._connect(tb, ta.pts[j])
                if status_b == _REACHED:
                    first, second = ta.branch(j)[::-1], tb.branch(jb)[1:]
                    raw = np.concatenate([first, second]) if a_is_start else np.concatenate([second[::-1], first[::-1]])
                    pts = self._smooth(raw, rng)
                    return Path(points=pts, cost=float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()))
            ta, tb = tb, ta
            a_is_start = not a_is_start
        return None

    def _smooth(self, pts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Greedy farthest-visible vertex pass, then random shortcuts between two random points
        ALONG the path (not only vertices), then the greedy pass again. Never lengthens it."""
        if self.options.shortcut_attempts <= 0:
            return pts
        pts = self._greedy(pts)
        for _ in range(self.options.shortcut_attempts):
            if len(pts) < 3:
                break
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            cum = np.concatenate([[0.0], np.cumsum(seg)])
            s1, s2 = np.sort(rng.random(2) * cum[-1])
            i, j = int(np.searchsorted(cum, s1, "right")) - 1, int(np.searchsorted(cum, s2, "right")) - 1
            if i == j:
                continue
            j = min(j, len(pts) - 2)
            p1 = pts[i] + (pts[i + 1] - pts[i]) * ((s1 - cum[i]) / max(seg[i], 1e-12))
            p2 = pts[j] + (pts[j + 1] - pts[j]) * ((s2 - cum[j]) / max(seg[j], 1e-12))
            if self.segment_valid(p1, p2):
                pts = np.concatenate([pts[: i + 1], [p1, p2], pts[j + 1 :]])
        return self._greedy(pts)

    def _greedy(self, pts: np.ndarray) -> np.ndarray:
        out, i = [pts[0]], 0
        while i < len(pts) - 1:
            j = len(pts) - 1
            while j > i + 1 and not self.segment_valid(pts[i], pts[j]):
                j -= 1
            out.append(pts[j])
            i = j
        return np.array(out)
