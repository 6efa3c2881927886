"""Inflation profile as nav2's inflation layer: lethal on obstacles, inscribed within the robot
radius, exponential decay out to the inflation radius, free beyond; unknown stays unknown."""

from __future__ import annotations

import numpy as np
import pytest

from maps.costmap import (
    INSCRIBED,
    LETHAL,
    NO_INFORMATION,
    InflationOptions,
    inflate,
    to_weights,
)
from maps.errors import PlanningError
from maps.grid import OccupancyGrid


def _single_obstacle(n=41, res=0.05):
    d = np.zeros((n, n), np.int8)
    d[n // 2, n // 2] = 100
    return OccupancyGrid(d, res)


def test_inflation_profile_matches_nav2_formula():
    g = _single_obstacle()
    o = InflationOptions(robot_radius=0.2, inflation_radius=0.8, cost_scaling_factor=3.0)
    cost = inflate(g, o)
    row = cost[20, 20:]  # walking right from the obstacle, 0.05 m per cell
    d = np.arange(row.size) * 0.05
    assert row[0] == LETHAL
    assert (row[(d > 0) & (d <= 0.2 + 1e-9)] == INSCRIBED).all()
    beyond = (d > 0.2 + 1e-9) & (d <= 0.8)
    expect = np.floor(252 * np.exp(-3.0 * (d[beyond] - 0.2)))
    assert np.array_equal(row[beyond], expect.astype(np.uint8))
    assert (np.diff(row[beyond].astype(int)) <= 0).all()  # falls off with distance
    assert (row[d > 0.8 + 1e-9] == 0).all()


def test_unknown_cells_neither_inflate_nor_become_free():
    d = np.full((10, 10), -1, np.int8)
    d[:, :5] = 0
    cost = inflate(OccupancyGrid(d, 0.1))
    assert (cost[:, 5:] == NO_INFORMATION).all() and (cost[:, :5] == 0).all()


def test_weights_block_collisions_and_grow_with_cost():
    cost = np.array([[0, 100, 252, INSCRIBED, LETHAL, NO_INFORMATION]], np.uint8)
    w = to_weights(cost, cost_factor=3.0)
    assert w[0, 0] == 1.0 and 1.0 < w[0, 1] < w[0, 2] == pytest.approx(4.0)
    assert np.isinf(w[0, 3:]).all()
    assert to_weights(cost, unknown_is_obstacle=False)[0, 5] == 1.0


def test_bad_options_are_refused():
    with pytest.raises(PlanningError, match="inflation_radius"):
        InflationOptions(robot_radius=0.5, inflation_radius=0.2)
