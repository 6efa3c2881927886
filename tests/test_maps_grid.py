"""World <-> cell transforms with an origin yaw: a world point lands in the cell whose centre is
within half a cell of it (in the grid's own axes), and cell centres map back to themselves."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.errors import MapError
from maps.grid import OccupancyGrid

coords = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(coords, coords, st.floats(-math.pi, math.pi), st.floats(0.01, 2.0), coords, coords)
def test_world_to_cell_inverts_cell_to_world(ox, oy, yaw, res, x, y):
    g = OccupancyGrid(np.zeros((4, 5)), res, (ox, oy, yaw))
    r, c = g.world_to_cell(x, y)
    cx, cy = g.cell_to_world(r, c)
    # the offset to the cell centre, in grid axes, is within half a cell
    dx, dy = x - cx, y - cy
    gx = math.cos(yaw) * dx + math.sin(yaw) * dy
    gy = -math.sin(yaw) * dx + math.cos(yaw) * dy
    assert abs(gx) <= res / 2 + 1e-6 and abs(gy) <= res / 2 + 1e-6
    rr, cc = g.world_to_cell(cx, cy)
    assert (int(rr), int(cc)) == (int(r), int(c))


def test_yaw_rotates_the_grid():
    g = OccupancyGrid(np.zeros((2, 3)), 1.0, (0.0, 0.0, math.pi / 2))
    # grid x axis points along world +y: cell (row 0, col 2) centre is at world (-0.5, 2.5)
    x, y = g.cell_to_world(0, 2)
    assert (float(x), float(y)) == pytest.approx((-0.5, 2.5))
    assert tuple(int(v) for v in g.world_to_cell(-0.5, 2.5)) == (0, 2)
    assert not g.inside(*g.world_to_cell(0.5, 0.5))


def test_lookup_and_bounds():
    g = OccupancyGrid(np.array([[0, 100], [-1, 0]]), 0.5, (1.0, 1.0, 0.0))
    assert g.world_bounds() == (1.0, 1.0, 2.0, 2.0)
    v = g.lookup(g.data.astype(float), np.array([1.7, 1.2, 9.0]), np.array([1.2, 1.7, 9.0]), 55.0)
    assert v.tolist() == [100.0, -1.0, 55.0]


def test_bad_grid_is_refused():
    with pytest.raises(MapError, match="resolution"):
        OccupancyGrid(np.zeros((2, 2)), 0.0)
    with pytest.raises(MapError, match="2-D"):
        OccupancyGrid(np.zeros(4), 0.1)
