"""A* on an occupancy grid: 8-connected, octile heuristic, per-cell weights from inflation costs.

Cost model: entering cell c costs step * weight[c], step = 1 straight and `diagonal_cost`
diagonally (sqrt 2 = true octile distance; 1.0 reproduces pyastar2d's model exactly). Weights
are >= 1 (inf = blocked), so the octile heuristic scaled by the smallest weight is admissible and
consistent. The search runs in a numba-compiled kernel (a lazy binary heap of packed uint64
(f, cell) keys over a padded grid) when numba is installed; otherwise in a pure-Python heapq
search with the same costs, just slower. Both are exercised by the tests.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from maps.costmap import to_weights
from maps.errors import GoalInCollision, PlanningError, StartInCollision
from maps.grid import OccupancyGrid
from maps.path import Path

try:  # numba is optional at run time: the planner falls back to Python
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None
    HAVE_NUMBA = False

_DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1], np.int64)
_DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1], np.int64)


def _kernel_py(w, h, wd, start, goal, diag, wmin, cut):  # noqa: C901 - mirrors the numba kernel
    """Reference implementation (also the fallback); same arguments as the compiled kernel."""
    n = h * wd
    g = np.full(n, np.inf)
    parent = np.full(n, -1, np.int64)
    closed = np.zeros(n, np.bool_)
    gr, gc = goal // wd, goal % wd
    wflat = w.ravel()
    g[start] = 0.0
    heap = [(0.0, 0.0, start)]
    while heap:
        _, _, cur = heapq.heappop(heap)
        if closed[cur]:
            continue
        closed[cur] = True
        if cur == goal:
            break
        r, c = divmod(cur, wd)
        gcur = g[cur]
        for k in range(8):
            nr, nc = r + _DR[k], c + _DC[k]
            if nr < 0 or nr >= h or nc < 0 or nc >= wd:
                continue
            nb = nr * wd + nc
            wn = wflat[nb]
            if closed[nb] or not wn < np.inf:
                continue
            straight = _DR[k] == 0 or _DC[k] == 0
            if not straight and not cut and (
                not wflat[r * wd + nc] < np.inf or not wflat[nr * wd + c] < np.inf
            ):
                continue
            ng = gcur + (wn if straight else diag * wn)
            if ng < g[nb]:
                g[nb] = ng
                parent[nb] = cur
                dr, dc = abs(nr - gr), abs(nc - gc)
                hh = wmin * (max(dr, dc) - min(dr, dc) + diag * min(dr, dc))
                heapq.heappush(heap, (ng + hh, hh, nb))
    return g[goal], parent


if HAVE_NUMBA:

    @numba.njit(cache=True, nogil=True)
    def _kernel_nb(wp, wd, start, goal, diag, wmin, cut):  # pragma: no cover - compiled
        """wp: flat weights of the grid PADDED with a border of inf, row width wd (= W + 2);
        start/goal are padded flat indices. The border removes every bounds check.

        The open list is a lazy binary heap of single uint64 keys: the float64 bits of f (>= 0, so
        their integer order is their numeric order) with the low bits replaced by the cell index.
        One array and integer compares make it ~30% faster than (f, cell) pairs; f keeps
        64 - log2(cells) bits (relative resolution ~1e-10 at 1M cells), far below any real cost
        difference, and equal keys break ties by cell index, deterministically."""
        n = wp.size
        g = np.full(n, np.inf)
        parent = np.full(n, -1, np.int32)
        closed = np.zeros(n, np.bool_)
        cap = max(1024, n // 8)
        hp = np.empty(cap, np.uint64)
        offs = np.array([-wd - 1, -wd, -wd + 1, -1, 1, wd - 1, wd, wd + 1], np.int64)
        side1 = np.array([-wd, 0, -wd, 0, 0, wd, 0, wd], np.int64)
        side2 = np.array([-1, 0, 1, 0, 0, -1, 0, 1], np.int64)
        isdiag = np.array([True, False, True, False, False, True, False, True])
        gr = goal // wd
        gc = goal - gr * wd
        g[start] = 0.0
        hp[0] = np.uint64(start)
        size = 1
        f64 = np.empty(1, np.float64)
        u64 = f64.view(np.uint64)
        nbits = 1
        while (1 << nbits) < n:
            nbits += 1
        shift = np.uint64(nbits)
        mask = np.uint64((1 << nbits) - 1)
        while size > 0:
            top = hp[0]
            cur = np.int64(top & mask)
            size -= 1
            if size > 0:
                last = hp[size]
                i = 0
                while True:
                    child = 2 * i + 1
                    if child >= size:
                        break
                    if child + 1 < size and hp[child + 1] < hp[child]:
                        child += 1
                    if hp[child] < last:
                        hp[i] = hp[child]
                        i = child
                    else:
                        break
                hp[i] = last
            if closed[cur]:
                continue
            closed[cur] = True
            if cur == goal:
                break
            gcur = g[cur]
            for k in range(8):
                nb = cur + offs[k]
                wn = wp[nb]
                if not wn < np.inf or closed[nb]:
                    continue
                d = isdiag[k]
                if d and not cut:
                    if not wp[cur + side1[k]] < np.inf or not wp[cur + side2[k]] < np.inf:
                        continue
                ng = gcur + (diag * wn if d else wn)
                if ng < g[nb]:
                    g[nb] = ng
                    parent[nb] = cur
                    nr = nb // wd
                    ar = abs(nr - gr)
                    ac = abs(nb - nr * wd - gc)
                    mn = min(ar, ac)
                    f64[0] = ng + wmin * (max(ar, ac) - mn + diag * mn)
                    key = ((u64[0] >> shift) << shift) | np.uint64(nb)
                    if size == cap:
                        cap *= 2
                        nh = np.empty(cap, np.uint64)
                        nh[:size] = hp[:size]
                        hp = nh
                    i = size
                    size += 1
                    while i > 0:
                        p = (i - 1) >> 1
                        if key < hp[p]:
                            hp[i] = hp[p]
                            i = p
                        else:
                            break
                    hp[i] = key
        return g[goal], parent


def _trace(parent: np.ndarray, start: int, goal: int, wd: int) -> np.ndarray:
    out = [goal]
    cur = goal
    while cur != start:
        cur = int(parent[cur])
        out.append(cur)
    idx = np.array(out[::-1], np.int64)
    return np.stack([idx // wd, idx % wd], axis=1)


def astar_grid(
    weights: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    diagonal_cost: float = math.sqrt(2.0),
    corner_cutting: bool = False,
    backend: str = "auto",
) -> tuple[np.ndarray, float] | None:
    """Cells (N, 2) (row, col) from start to goal and their cost, or None if unreachable.

    weights: float [H, W], >= 1 where passable, inf where blocked. Raises StartInCollision /
    GoalInCollision when an end is blocked or off the grid.
    """
    w = np.asarray(weights)
    h, wd = w.shape
    for name, (r, c), err in (("start", start, StartInCollision), ("goal", goal, GoalInCollision)):
        if not (0 <= r < h and 0 <= c < wd):
            raise err(f"A*: {name} cell {(r, c)} is outside the {h}x{wd} grid")
        if not w[r, c] < np.inf:
            raise err(f"A*: {name} cell {(r, c)} is blocked (obstacle, inflation or hazard)")
    wmin = float(np.min(w, initial=np.inf, where=np.isfinite(w)))
    wmin = wmin if np.isfinite(wmin) else 1.0
    if wmin < 1.0 - 1e-9:
        raise PlanningError(f"A*: weights must be >= 1 (got a minimum of {wmin})")
    if diagonal_cost < 1.0:
        raise PlanningError(f"A*: diagonal_cost must be >= 1, got {diagonal_cost}")
    use_nb = backend == "numba" or (backend == "auto" and HAVE_NUMBA)
    if use_nb and not HAVE_NUMBA:
        raise PlanningError("A*: backend 'numba' asked for but numba is not installed")
    if use_nb:
        wp = np.full((h + 2, wd + 2), np.inf)
        wp[1:-1, 1:-1] = w
        s = (int(start[0]) + 1) * (wd + 2) + int(start[1]) + 1
        g = (int(goal[0]) + 1) * (wd + 2) + int(goal[1]) + 1
        cost, parent = _kernel_nb(wp.ravel(), wd + 2, s, g, float(diagonal_cost), wmin, bool(corner_cutting))
        if not np.isfinite(cost):
            return None
        return _trace(parent, s, g, wd + 2) - 1, float(cost)
    s, g = int(start[0]) * wd + int(start[1]), int(goal[0]) * wd + int(goal[1])
    cost, parent = _kernel_py(w.astype(np.float64), h, wd, s, g, float(diagonal_cost), wmin, bool(corner_cutting))
    if not np.isfinite(cost):
        return None
    return _trace(parent, s, g, wd), float(cost)


@dataclass(frozen=True)
class AStarOptions:
    """diagonal_cost: multiplier of a diagonal step (sqrt 2 = geometric; 1.0 = pyastar2d's model).
    corner_cutting: allow a diagonal step between two blocked cells (pyastar2d does).
    cost_factor: how much inflation cost weighs against distance (see costmap.to_weights).
    unknown_is_obstacle: plan through unknown cells or not.
    backend: "auto" (numba if installed), "numba" or "python".
    """

    diagonal_cost: float = math.sqrt(2.0)
    corner_cutting: bool = False
    cost_factor: float = 3.0
    unknown_is_obstacle: bool = True
    backend: str = "auto"


class AStarPlanner:
    """Global planner in world metres over a grid's cost layer (swap costs every frame)."""

    def __init__(self, grid: OccupancyGrid, costs: np.ndarray, options: AStarOptions | None = None) -> None:
        self.grid = grid
        self.options = options or AStarOptions()
        self.set_costs(costs)

    def set_costs(self, costs: np.ndarray) -> None:
        """New nav2-scale costs (uint8 [H, W]), e.g. static inflation + this frame's hazards."""
        if costs.shape != self.grid.data.shape:
            raise PlanningError(f"A*: costs shape {costs.shape} != grid shape {self.grid.data.shape}")
        self.costs = costs
        self.weights = to_weights(costs, cost_factor=self.options.cost_factor,
                                  unknown_is_obstacle=self.options.unknown_is_obstacle)

    def _cell(self, p: tuple[float, float]) -> tuple[int, int]:
        r, c = self.grid.world_to_cell(p[0], p[1])
        return int(r), int(c)

    def _check_end(self, name: str, p: tuple[float, float], cell: tuple[int, int], err: type) -> None:
        """A blocked or off-map end, said in world metres (and the cell), as a user gave it."""
        r, c = cell
        h, w = self.weights.shape
        where = f"A*: {name} ({p[0]:.2f}, {p[1]:.2f}) m (cell row {r}, col {c})"
        if not (0 <= r < h and 0 <= c < w):
            x0, y0, x1, y1 = self.grid.world_bounds()
            raise err(f"{where} is outside the map, which spans x {x0:.2f} to {x1:.2f} m, "
                      f"y {y0:.2f} to {y1:.2f} m")
        if not self.weights[r, c] < np.inf:
            raise err(f"{where} is blocked (obstacle, inflation or hazard)")

    def plan(self, start: tuple[float, float], goal: tuple[float, float]) -> Path | None:
        """Cell-centre path from the start's cell to the goal's, the exact start/goal points as
        its ends; cost in weighted metres. None when no path exists."""
        o = self.options
        s_cell, g_cell = self._cell(start), self._cell(goal)
        for name, p, cell, err in (("start", start, s_cell, StartInCollision), ("goal", goal, g_cell, GoalInCollision)):
            self._check_end(name, p, cell, err)
        found = astar_grid(self.weights, s_cell, g_cell, diagonal_cost=o.diagonal_cost,
                           corner_cutting=o.corner_cutting, backend=o.backend)
        if found is None:
            return None
        cells, cost = found
        x, y = self.grid.cell_to_world(cells[:, 0], cells[:, 1])
        pts = np.stack([x, y], axis=1)
        pts[0] = start
        pts[-1] = goal
        return Path(points=pts, cost=cost * self.grid.resolution, cells=cells)
