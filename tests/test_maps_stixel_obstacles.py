"""Obstacles seen only by the stixels divert the planner: their floor points go into the
costmap inflated by the robot radius, and decay when they are not seen again."""

from __future__ import annotations

import numpy as np
import pytest

from maps.costmap import INSCRIBED
from maps.dwa import RobotState
from maps.grid import OccupancyGrid
from maps.navigate import Navigator, NavOptions
from maps.obstacle_layer import ObstacleMemory

START, GOAL = (1.0, 4.0), (7.0, 4.0)
# a box on the floor across the straight route: its front face as the stixels see it
BOX = np.array([[4.0, y, 0.0] for y in np.arange(3.8, 4.21, 0.05)])


def _room() -> OccupancyGrid:
    d = np.zeros((160, 160), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    return OccupancyGrid(d, 0.05)


def _off_line(path: np.ndarray) -> float:
    return float(np.abs(path[:, 1] - START[1]).max())


def _min_distance(path: np.ndarray, points: np.ndarray) -> float:
    p = path
    # the path densely, not only its cell centres: the straight pieces between them count
    seg = np.concatenate([np.linspace(a, b, 6) for a, b in zip(p[:-1], p[1:], strict=True)])
    return float(np.hypot(seg[:, None, 0] - points[None, :, 0],
                          seg[:, None, 1] - points[None, :, 1]).min())


def test_path_goes_round_stixel_obstacles_keeping_the_radius_then_straight_after_decay() -> None:
    o = NavOptions(robot_radius=0.2, obstacle_decay_s=1.0)
    nav = Navigator(_room(), GOAL, o)
    here = RobotState(*START, 0.0)
    nav.frame(0.0, here, [])
    straight = nav.path.points.copy()
    assert _off_line(straight) < 0.03  # nothing seen: straight across the room

    _, _, rec = nav.frame(0.1, here, [], obstacles=BOX)
    assert rec.replan == "blocked"
    around = nav.path.points.copy()
    assert _off_line(around) > 0.3  # diverted round the box
    # every point of the new path keeps the robot radius from every obstacle point
    assert _min_distance(around, BOX) >= o.robot_radius
    # re-observed: kept, no new path
    for k in range(2, 8):
        _, _, rec = nav.frame(0.1 * k, here, [], obstacles=BOX)
        assert rec.replan == "" and np.array_equal(nav.path.points, around)

    # no longer seen: it stays until it has decayed, then the way is open again
    t, reasons = 0.7, []
    while t < 3.0:
        t += 0.1
        _, _, rec = nav.frame(t, here, [])
        reasons.append(rec.replan)
        if rec.replan:
            break
    assert reasons[-1] == "obstacle cleared" and t > 0.7 + o.obstacle_decay_s
    assert all(r == "" for r in reasons[:-1])
    assert _off_line(nav.path.points) < 0.03


def test_without_the_layer_the_same_box_is_driven_through() -> None:
    """The check can fail: a hazard-only planner (the box has no class) keeps the straight
    path, which passes through the box."""
    nav = Navigator(_room(), GOAL, NavOptions())
    here = RobotState(*START, 0.0)
    nav.frame(0.0, here, [])
    nav.frame(0.1, here, [], obstacles=None)
    assert _off_line(nav.path.points) < 0.03
    assert _min_distance(nav.path.points, BOX) < 0.05


def test_marked_cells_are_inflated_and_fade() -> None:
    g = _room()
    mem = ObstacleMemory(g, robot_radius=0.2, decay_s=2.0)
    mem.observe(0.0, np.array([[4.0, 4.0], [np.nan, 1.0], [50.0, 50.0]]))  # NaN, off the map: ignored
    assert len(mem.cells()) == 1
    r, c = (int(v) for v in g.world_to_cell(4.0, 4.0))
    fresh = mem.stamp(np.zeros(g.data.shape, np.uint8))
    assert fresh[r, c] == INSCRIBED and fresh[r, c + 4] == INSCRIBED  # 0.2 m: still inside
    assert fresh[r, c + 5] < INSCRIBED and fresh[r, c + 6] > 0  # beyond: the decaying band
    assert fresh[r, c + 20] == 0
    mem.observe(1.5, None)
    old = mem.stamp(np.zeros(g.data.shape, np.uint8))
    assert old[r, c + 4] == INSCRIBED and 0 < old[r, c + 6] < fresh[r, c + 6]
    (cx, cy), = mem.points()
    assert mem.clearance(np.array([cx + 0.5]), np.array([cy]))[0] == pytest.approx(0.5 - 0.025 - 0.2)
    assert mem.observe(2.1, None) == [(r, c)]
    assert len(mem.cells()) == 0
    assert np.isinf(mem.clearance(np.array([4.0]), np.array([4.0]))[0])


def test_live_pipeline_plan_stage_uses_the_stixel_points() -> None:
    from app.pipeline import Frame, FrameResult, Plan

    nav = Navigator(_room(), GOAL, NavOptions())
    plan = Plan(nav, lambda: GOAL)
    res = FrameResult(frame=Frame(t=0.0, pose=(*START, 0.0)))
    plan(res)
    assert _off_line(res.path) < 0.03
    res = FrameResult(frame=Frame(t=0.1, pose=(*START, 0.0)), obstacle_points=BOX)
    plan(res)
    assert res.replan == "blocked" and _off_line(res.path) > 0.3
