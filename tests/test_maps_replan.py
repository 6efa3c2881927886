"""The replanning rule of Macias-Garcia et al. fires exactly when a hazard enters the safety margin or the goal
moves more than R from the path's end, and not otherwise."""

from __future__ import annotations

import numpy as np
import pytest

from maps.clearance import ClearanceField
from maps.grid import OccupancyGrid
from maps.path import Path
from maps.replan import ReplanOptions, ReplanRule


@pytest.fixture
def field():
    g = OccupancyGrid(np.zeros((80, 120), np.int8), 0.05, (-1.0, -2.0, 0.0))
    return ClearanceField(g, robot_radius=0.2)


PATH = Path(points=np.array([[0.0, 0.0], [4.0, 0.0]]), cost=4.0)
RULE = ReplanRule(ReplanOptions(safety_margin=0.2, goal_radius=0.6, check_step=0.05))


def test_keeps_path_when_nothing_changes(field):
    field.set_hazards([("person", 2.0, 1.5, 0.1)])
    d = RULE.check(PATH, (4.0, 0.0), field)
    assert not d.replan and d.reason == ""


@pytest.mark.parametrize("offset,expect", [(0.49, True), (0.51, False)])
def test_hazard_entering_the_margin_triggers(field, offset, expect):
    # clearance at the nearest path point = offset - radius 0.1 - robot 0.2; margin 0.2 -> 0.5 m
    field.set_hazards([("person", 2.0, offset, 0.1)])
    d = RULE.check(PATH, (4.0, 0.0), field)
    assert d.replan is expect and (d.reason == "blocked") is expect


@pytest.mark.parametrize("dy,expect", [(0.59, False), (0.61, True)])
def test_goal_moving_more_than_R(field, dy, expect):
    d = RULE.check(PATH, (4.0, dy), field)
    assert d.replan is expect and (d.reason == "goal moved") is expect


def test_hazard_behind_the_robot_is_ignored(field):
    field.set_hazards([("person", 0.5, 0.0, 0.1)])
    assert RULE.check(PATH, (4.0, 0.0), field).replan
    assert not RULE.check(PATH, (4.0, 0.0), field, from_point=(2.0, 0.0)).replan


def test_no_path_means_replan(field):
    assert RULE.check(None, (1.0, 1.0), field).reason == "no path"


def test_robot_already_inside_a_margin_is_not_blocked_by_its_own_exit(field):
    # a person came up to the robot (at x = 1): the path away from it must not count as blocked
    field.set_hazards([("person", 1.0, 0.3, 0.1)])
    assert not RULE.check(PATH, (4.0, 0.0), field, from_point=(1.0, 0.0)).replan
    # ... but a second hazard further along still does
    field.set_hazards([("person", 1.0, 0.3, 0.1), ("person", 3.0, 0.3, 0.1)])
    assert RULE.check(PATH, (4.0, 0.0), field, from_point=(1.0, 0.0)).reason == "blocked"
