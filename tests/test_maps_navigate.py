"""The simulated drive: start -> goal among moving hazards with replanning, coloured paths and a
zone history; the red-zone reaction stops forward motion and turns away."""

from __future__ import annotations

import numpy as np
import pytest

from maps.grid import OccupancyGrid
from maps.navigate import NavOptions, navigate
from maps.zones import RED, YELLOW, ZONE_COLOURS


def _hall():
    d = np.zeros((160, 160), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    d[50:110, 75:85] = 100  # a pillar in the middle
    return OccupancyGrid(d, 0.05)


def _room():
    d = np.zeros((160, 160), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    return OccupancyGrid(d, 0.05)


def test_drive_replans_around_a_walking_person():
    g = _room()

    def hazards(t):  # a person walking up across the direct route, a staircase beside it
        return [("person", 4.0, 1.5 + 0.3 * t, 0.2), ("staircase", 6.0, 6.5, 0.3)]

    r = navigate(g, (1.0, 4.0, 0.0), (7.0, 4.0), hazards, NavOptions(max_time=60))
    s = r.summary()
    assert r.reached and not r.collided, s
    assert s["min_hazard_clearance_m"] > 0.0 and s["min_obstacle_clearance_m"] > 0.0
    reasons = [why for _, why in r.replans]
    assert reasons[0] == "no path" and len(reasons) >= 2  # first plan + at least one hazard replan
    # every recorded path comes with UI-ready coloured segments
    for _, path, cp in r.paths:
        assert cp.segments.shape == (len(path.points) - 1, 2, 3)
        assert np.array_equal(cp.colours, ZONE_COLOURS[cp.zones])
    assert len(r.zones) == len(r.frames) and r.zone_history[0][0] == 0.0


def test_red_zone_stops_forward_motion_and_turns_away():
    g = _hall()

    def hazards(t):  # a person steps right in front of the robot at t = 1 s, then leaves at 4 s
        if 1.0 <= t < 4.0:
            return [("person", 2.0, 1.0, 0.2)]
        return [("person", 2.0, 7.0, 0.2)]

    r = navigate(g, (1.0, 1.0, 0.0), (7.0, 1.5), hazards, NavOptions(max_time=60))
    red = [f for f in r.frames if f.zone == RED]
    assert red, r.zone_history
    first = red[0]
    assert first.v == 0.0 and abs(first.w) > 0  # no forward motion, turning
    # while red it never drives towards the person
    for f in red:
        towards = np.cos(f.yaw) * (2.0 - f.x) + np.sin(f.yaw) * (1.0 - f.y)
        assert f.v == 0.0 or towards < 0
    assert r.reached and not r.collided
    assert any(f.zone == YELLOW for f in r.frames) or any(z == "green" for _, z in r.zone_history)


def test_goal_that_moves_more_than_R_triggers_a_replan():
    g = _hall()
    r = navigate(g, (1.0, 1.0, 0.0), lambda t: (7.0, 1.5) if t < 2.0 else (7.0, 3.0), (),
                 NavOptions(max_time=60))
    assert r.reached
    assert [why for _, why in r.replans][:2] == ["no path", "goal moved"]
    assert np.hypot(*(r.positions[-1] - (7.0, 3.0))) <= 0.2 + 1e-9


def test_start_inside_a_wall_is_reported_as_a_collision():
    g = _hall()
    r = navigate(g, (0.02, 0.02, 0.0), (7.0, 7.0), (), NavOptions(max_time=1))
    assert r.collided and not r.reached and r.frames[0].obstacle_clearance < 0


def test_drive_through_the_simulated_world_past_a_walking_person():
    """[sim]'s procedural building (seed 0): cross a corridor one of its people walks along,
    with the world's hazard objects as keep-out discs. People there do not avoid the robot, so
    the robot's duty is: never touch a wall, never drive towards a person it is in red with."""
    from maps.astar import HAVE_NUMBA

    if not HAVE_NUMBA:  # the pure-Python A* fallback takes seconds per replan on this map
        pytest.skip("numba not installed: frame-rate replanning on the sim world needs the compiled A*")
    from maps.costmap import InflationOptions
    from maps.navigate import sim_crossing, sim_hazards
    from maps.sim.world import build_world

    world = build_world(0)
    opts = NavOptions(robot_radius=0.3, inflation=InflationOptions(robot_radius=0.3, inflation_radius=0.7),
                      max_time=60)
    ends = sim_crossing(world, opts)
    if ends is None:
        pytest.skip("this sim world has no walking route with free ground on both sides")
    start, goal = ends
    r = navigate(world.grid, (start[0], start[1], 0.0), (goal[0], goal[1]), lambda t: sim_hazards(world, t), opts)
    s = r.summary()
    assert r.reached and s["min_obstacle_clearance_m"] > 0.0, s
    assert len(r.replans) >= 1 and len(r.zone_history) >= 1
    for f in r.frames:
        if f.zone == RED and f.v > 0:
            people = [h for h in sim_hazards(world, f.t) if h.class_name == "person"]
            near = min(people, key=lambda h: np.hypot(h.x - f.x, h.y - f.y))
            assert np.cos(f.yaw) * (near.x - f.x) + np.sin(f.yaw) * (near.y - f.y) < 0
    assert all(cp.colours.shape == (len(p.points) - 1, 3) for _, p, cp in r.paths)
