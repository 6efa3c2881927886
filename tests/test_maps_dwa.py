"""DWA: respects velocity/acceleration limits, reaches a goal in an open map without collision,
and goes around an obstacle on its path."""

from __future__ import annotations

import numpy as np
import pytest

from maps.clearance import ClearanceField
from maps.dwa import DWAController, DWAOptions, RobotState, lookahead_point, step
from maps.grid import OccupancyGrid


def _drive(field, start, path, opts, steps=400, tol=0.15):
    ctl = DWAController(field, opts)
    s = start
    goal = np.asarray(path[-1], float)
    track = [s]
    for _ in range(steps):
        if np.hypot(s.x - goal[0], s.y - goal[1]) < tol:
            return s, track, True
        cmd = ctl.control(s, np.asarray(path, float))
        assert opts.min_speed - 1e-9 <= cmd.v <= opts.max_speed + 1e-9
        assert abs(cmd.w) <= opts.max_yaw_rate + 1e-9
        assert abs(cmd.v - s.v) <= opts.max_accel * opts.dt + 1e-9
        assert abs(cmd.w - s.w) <= opts.max_yaw_accel * opts.dt + 1e-9
        s = step(s, cmd.v, cmd.w, opts.dt)
        track.append(s)
    return s, track, False


def test_reaches_goal_in_open_map_without_collision():
    g = OccupancyGrid(np.zeros((100, 100), np.int8), 0.05)
    d = g.data.copy()
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    g = g.with_data(d)
    field = ClearanceField(g, robot_radius=0.2)
    opts = DWAOptions()
    s, track, ok = _drive(field, RobotState(0.6, 0.6, np.pi / 2), [(0.6, 0.6), (4.2, 4.0)], opts)
    assert ok
    xs, ys = np.array([t.x for t in track]), np.array([t.y for t in track])
    assert (field(xs, ys) >= 0).all()


def test_goes_around_an_obstacle_on_the_straight_line():
    d = np.zeros((100, 140), np.int8)
    d[40:60, 60:70] = 100  # a 0.5 x 1 m box between start and goal
    g = OccupancyGrid(d, 0.05)
    field = ClearanceField(g, robot_radius=0.2)
    # a global path that bends around the box, as A* would give
    path = [(0.5, 2.5), (3.0, 3.6), (4.0, 3.6), (6.5, 2.5)]
    s, track, ok = _drive(field, RobotState(0.5, 2.5, 0.0), path, DWAOptions(), steps=600)
    assert ok
    xs, ys = np.array([t.x for t in track]), np.array([t.y for t in track])
    assert (field(xs, ys) >= 0).all()


def test_lookahead_point_walks_along_the_path():
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    assert np.allclose(lookahead_point(path, np.array([0.5, 0.3]), 1.0), (1.5, 0.0))
    assert np.allclose(lookahead_point(path, np.array([1.9, 0.1]), 1.0), (2.0, 0.9), atol=0.01)
    assert np.allclose(lookahead_point(path, np.array([2.0, 1.9]), 1.0), (2.0, 2.0))


def test_step_follows_an_arc():
    s = step(RobotState(0, 0, 0), 1.0, np.pi / 2, 1.0)  # quarter circle of radius 2/pi
    assert (s.x, s.y) == pytest.approx((2 / np.pi, 2 / np.pi)) and s.yaw == pytest.approx(np.pi / 2)
