"""A*: same optimal cost as a Dijkstra reference and as pyastar2d (in pyastar2d's cost model),
paths that are valid on the inflated grid, and named errors for blocked ends."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from maps.astar import HAVE_NUMBA, AStarOptions, AStarPlanner, astar_grid
from maps.costmap import InflationOptions, inflate
from maps.errors import GoalInCollision, StartInCollision
from maps.grid import OccupancyGrid

BACKENDS = ["python"] + (["numba"] if HAVE_NUMBA else [])


def _random_weights(seed: int, h=24, w=31, p_block=0.25):
    rng = np.random.default_rng(seed)
    wt = (1.0 + rng.random((h, w)) * 4.0).astype(np.float32)
    wt[rng.random((h, w)) < p_block] = np.inf
    wt[0, 0] = wt[-1, -1] = 1.0
    return wt


def _dijkstra_cost(wt, start, goal, diag, cut):
    """Independent reference: the same move model as a sparse graph, scipy's Dijkstra."""
    h, w = wt.shape
    rows, cols, vals = [], [], []
    for r in range(h):
        for c in range(w):
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    nr, nc = r + dr, c + dc
                    if (dr, dc) == (0, 0) or not (0 <= nr < h and 0 <= nc < w):
                        continue
                    if not np.isfinite(wt[nr, nc]) or not np.isfinite(wt[r, c]):
                        continue
                    if dr and dc and not cut and not (np.isfinite(wt[r, nc]) and np.isfinite(wt[nr, c])):
                        continue
                    rows.append(r * w + c)
                    cols.append(nr * w + nc)
                    vals.append(float(wt[nr, nc]) * (diag if dr and dc else 1.0))
    graph = csr_matrix((vals, (rows, cols)), shape=(h * w, h * w))
    d = dijkstra(graph, indices=start[0] * w + start[1])
    return d[goal[0] * w + goal[1]]


def _path_cost(wt, cells, diag):
    steps = np.abs(np.diff(cells, axis=0)).sum(axis=1)
    assert (np.abs(np.diff(cells, axis=0)).max(axis=1) == 1).all()  # 8-connected moves
    mult = np.where(steps == 2, diag, 1.0)
    return float((wt[cells[1:, 0], cells[1:, 1]] * mult).sum())


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("diag,cut", [(math.sqrt(2), False), (math.sqrt(2), True), (1.0, True)])
def test_cost_equals_dijkstra(backend, seed, diag, cut):
    wt = _random_weights(seed)
    goal = (wt.shape[0] - 1, wt.shape[1] - 1)
    ref = _dijkstra_cost(wt, (0, 0), goal, diag, cut)
    got = astar_grid(wt, (0, 0), goal, diagonal_cost=diag, corner_cutting=cut, backend=backend)
    if not np.isfinite(ref):
        assert got is None
        return
    cells, cost = got
    assert cost == pytest.approx(ref, rel=1e-9)
    assert _path_cost(wt, cells, diag) == pytest.approx(cost, rel=1e-9)
    assert np.isfinite(wt[cells[:, 0], cells[:, 1]]).all()
    assert tuple(cells[0]) == (0, 0) and tuple(cells[-1]) == goal


@pytest.mark.parametrize("seed", range(8))
def test_cost_equals_pyastar2d(seed):
    pyastar2d = pytest.importorskip("pyastar2d")
    wt = _random_weights(seed, 40, 50, 0.2)
    goal = (39, 49)
    ref = pyastar2d.astar_path(wt, (0, 0), goal, allow_diagonal=True)
    got = astar_grid(wt, (0, 0), goal, diagonal_cost=1.0, corner_cutting=True)
    if ref is None:
        assert got is None
        return
    ref_cost = float(wt[ref[1:, 0], ref[1:, 1]].astype(np.float64).sum())
    assert got[1] == pytest.approx(ref_cost, rel=1e-6)


def _room():
    d = np.zeros((60, 80), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    d[:45, 40] = 100  # a wall with a gap at the top
    return OccupancyGrid(d, 0.05, (-1.0, -1.0, 0.0))


def test_world_plan_is_collision_free_on_inflated_grid():
    g = _room()
    costs = inflate(g, InflationOptions(robot_radius=0.2, inflation_radius=0.5))
    planner = AStarPlanner(g, costs)
    path = planner.plan((0.0, 0.0), (2.5, 0.0))
    assert path is not None
    assert np.allclose(path.points[0], (0.0, 0.0)) and np.allclose(path.points[-1], (2.5, 0.0))
    assert (costs[path.cells[:, 0], path.cells[:, 1]] < 253).all()
    # the wall forces a detour through the gap at the top (y > 1.25 m above the wall's end)
    assert path.points[:, 1].max() > 1.25 + 0.2
    assert path.length > 2.5 and path.cost >= path.length - 1e-9


def test_blocked_ends_raise_named_errors():
    g = _room()
    planner = AStarPlanner(g, inflate(g), AStarOptions(backend="python"))
    with pytest.raises(StartInCollision, match="start"):
        planner.plan((-0.98, 0.0), (0.5, 0.5))
    with pytest.raises(GoalInCollision, match="outside"):
        planner.plan((0.0, 0.0), (50.0, 0.0))


def test_unreachable_goal_returns_none():
    g = _room()
    d = g.data.copy()
    d[:, 40] = 100
    g2 = g.with_data(d)
    assert AStarPlanner(g2, inflate(g2)).plan((0.0, 0.0), (2.5, 0.0)) is None
