"""RRT-Connect: collision-free paths that keep the safety radius from walls and hazards,
reproducible per seed, bounded to the area around the robot, named errors."""

from __future__ import annotations

import numpy as np
import pytest

from maps.clearance import ClearanceField
from maps.errors import GoalInCollision, PlanningError, StartInCollision
from maps.grid import OccupancyGrid
from maps.rrt import RRTConnectPlanner, RRTOptions


def _zigzag():
    d = np.zeros((160, 160), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    d[:120, 50] = 100
    d[40:, 110] = 100
    return OccupancyGrid(d, 0.05, (0.0, 0.0, 0.0))


HAZARDS = [("person", 4.0, 6.8, 0.2), ("staircase", 6.5, 4.0, 0.3)]


def _assert_valid(grid, path, safety, hazards):
    f = ClearanceField(grid)
    f.set_hazards(hazards)
    for a, b in zip(path.points[:-1], path.points[1:], strict=True):
        t = np.linspace(0, 1, 200)[:, None]
        p = a + t * (b - a)
        # the planner checks every half cell; allow that much lookup quantisation
        assert (f(p[:, 0], p[:, 1]) >= safety - grid.resolution).all()


@pytest.mark.parametrize("seed", range(5))
def test_paths_are_valid_with_safety_radius(seed):
    g = _zigzag()
    opts = RRTOptions(seed=seed, area_size=16.0, safety_radius=0.2)
    planner = RRTConnectPlanner(g, opts, hazards=HAZARDS)
    path = planner.plan((1.0, 1.0), (7.0, 1.0))
    assert path is not None
    assert np.allclose(path.points[0], (1, 1)) and np.allclose(path.points[-1], (7, 1))
    _assert_valid(g, path, 0.2, HAZARDS)
    # it must go over wall 1 (top gap, y > 6 m) and under wall 2 (bottom gap, y < 2 m)
    assert path.points[:, 1].max() > 6.0 + 0.2
    assert path.cost == pytest.approx(path.length) and path.length > 6.0


def test_same_seed_same_path_other_seed_other_path():
    g = _zigzag()
    runs = [RRTConnectPlanner(g, RRTOptions(seed=s, area_size=16.0), hazards=HAZARDS).plan((1, 1), (7, 1))
            for s in (3, 3, 4)]
    assert np.array_equal(runs[0].points, runs[1].points)
    assert not np.array_equal(runs[0].points, runs[2].points)


def test_smoothing_shortens_the_raw_path():
    g = _zigzag()
    raw = RRTConnectPlanner(g, RRTOptions(seed=2, area_size=16.0, shortcut_attempts=0)).plan((1, 1), (7, 1))
    smooth = RRTConnectPlanner(g, RRTOptions(seed=2, area_size=16.0)).plan((1, 1), (7, 1))
    assert smooth.length <= raw.length + 1e-9 and len(smooth.points) <= len(raw.points)


def test_hazard_changes_the_path():
    g = OccupancyGrid(np.zeros((100, 100), np.int8), 0.05)
    p = RRTConnectPlanner(g, RRTOptions(seed=0, safety_radius=0.2))
    straight = p.plan((0.5, 2.5), (4.5, 2.5))
    assert len(straight.points) == 2
    p.set_hazards([("person", 2.5, 2.5, 0.3)])
    around = p.plan((0.5, 2.5), (4.5, 2.5))
    assert len(around.points) > 2
    _assert_valid(g, around, 0.2, [("person", 2.5, 2.5, 0.3)])


def test_errors_are_named():
    g = _zigzag()
    p = RRTConnectPlanner(g, RRTOptions(area_size=8.0))
    with pytest.raises(StartInCollision):
        p.plan((2.5, 1.0), (1.0, 1.0))  # on wall 1
    with pytest.raises(GoalInCollision):
        p.plan((1.0, 1.0), (1.0, 0.1))  # within 0.2 m of the outer wall
    with pytest.raises(PlanningError, match="planning area"):
        p.plan((1.0, 1.0), (7.0, 1.0))  # 6 m away: outside the 8 x 8 m square


def test_no_path_returns_none():
    d = np.zeros((60, 60), np.int8)
    d[:, 30] = 100
    p = RRTConnectPlanner(OccupancyGrid(d, 0.05), RRTOptions(max_samples=300))
    assert p.plan((0.5, 1.5), (2.5, 1.5)) is None


def test_compiled_and_numpy_segment_checks_give_the_same_path():
    from maps.rrt import HAVE_NUMBA

    if not HAVE_NUMBA:
        pytest.skip("numba not installed: only the numpy check exists")
    g = _zigzag()
    a = RRTConnectPlanner(g, RRTOptions(seed=7, area_size=16.0), hazards=HAZARDS, compiled=True).plan((1, 1), (7, 1))
    b = RRTConnectPlanner(g, RRTOptions(seed=7, area_size=16.0), hazards=HAZARDS, compiled=False).plan((1, 1), (7, 1))
    assert np.array_equal(a.points, b.points)
