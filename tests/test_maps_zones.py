"""Safety zones: the red invariant (property-tested), segment colours for the UI, hysteresis,
and the hazard layer's keep-out discs."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.costmap import INSCRIBED
from maps.grid import OccupancyGrid
from maps.hazard_layer import HazardLayer
from maps.zones import (
    GREEN,
    RED,
    YELLOW,
    ZONE_COLOURS,
    ZoneSettings,
    ZoneTracker,
    colour_path,
    point_clearance,
)

xy = st.tuples(st.floats(-5, 5), st.floats(-5, 5))
hazard = st.tuples(st.sampled_from(["person", "staircase", "glass_door"]), st.floats(-5, 5),
                   st.floats(-5, 5), st.floats(0, 0.5))


@settings(max_examples=150, deadline=None)
@given(st.lists(xy, min_size=2, max_size=8), st.lists(hazard, min_size=1, max_size=5),
       st.floats(0.05, 1.0), st.floats(0.0, 0.5))
def test_points_closer_than_red_are_never_yellow_or_green(path, hazards, red, robot_radius):
    s = ZoneSettings(red=red, yellow=red + 0.5, robot_radius=robot_radius)
    pts = np.array(path)
    cp = colour_path(pts, hazards, s)
    assert cp.segments.shape == (len(pts) - 1, 2, 3) and cp.colours.shape == (len(pts) - 1, 3)
    t = np.linspace(0, 1, 41)[:, None]
    tracker = ZoneTracker(s)
    for i in range(len(pts) - 1):
        samples = pts[i] + t * (pts[i + 1] - pts[i])
        c = point_clearance(samples, hazards, robot_radius)
        if (c < red).any():
            assert cp.zones[i] == RED and np.array_equal(cp.colours[i], ZONE_COLOURS[RED])
        for ci in c:
            if ci < red:
                assert tracker.update(float(ci)) == RED
            else:
                tracker.update(float(ci))


def test_segment_colours_by_clearance():
    s = ZoneSettings(red=0.5, yellow=1.0, robot_radius=0.2)
    hz = [("person", 0.0, 0.0, 0.1)]
    # along y = 0.6 (0.3 m clear), up at x = 1 (nearest at (1, 0.6)), then along y = 1.1
    pts = np.array([[-1, 0.6], [1, 0.6], [1, 1.1], [3, 1.1]])
    cp = colour_path(pts, hz, s)
    assert cp.zones.tolist() == [RED, YELLOW, GREEN]
    assert np.allclose(cp.clearance[0], 0.3) and np.allclose(cp.clearance[2], np.hypot(1, 1.1) - 0.3)
    far = colour_path(np.array([[5.0, 5.0], [6.0, 5.0]]), hz, s)
    assert far.zones.tolist() == [GREEN]


def test_hysteresis_needs_margin_to_step_down():
    tr = ZoneTracker(ZoneSettings(red=0.5, yellow=1.0, hysteresis=0.1))
    seq = [2.0, 0.9, 0.45, 0.55, 0.59, 0.61, 1.05, 1.11, 0.3]
    got = [tr.update(c) for c in seq]
    assert got == [GREEN, YELLOW, RED, RED, RED, YELLOW, YELLOW, GREEN, RED]


def test_hazard_layer_discs_grow_with_danger_and_follow_hazards():
    g = OccupancyGrid(np.zeros((100, 100), np.int8), 0.05)
    layer = HazardLayer(g, {"staircase": 1.0, "furniture": 0.2}, robot_radius=0.2)
    c1 = layer.update([("staircase", 1.0, 2.5), ("furniture", 4.0, 2.5)])
    blocked_stairs = (c1[:, :50] >= INSCRIBED).sum()
    blocked_chair = (c1[:, 50:] >= INSCRIBED).sum()
    assert blocked_stairs > 4 * blocked_chair > 0
    r, c = g.world_to_cell(1.0 + 1.15, 2.5)  # inside 1.0 + 0.2 robot radius
    assert c1[r, c] == INSCRIBED
    r, c = g.world_to_cell(1.0 + 1.3, 2.5)  # just beyond: decaying band, passable
    assert 0 < c1[r, c] < INSCRIBED
    c2 = layer.update([("staircase", 3.0, 2.5, 0.0)])  # moved: old disc gone
    assert c2[g.world_to_cell(1.0, 2.5)] == 0 and c2[g.world_to_cell(3.0, 2.5)] == INSCRIBED
    assert layer.clearance(np.array([3.0 + 1.5]), np.array([2.5]))[0] == np.float64(0.5)


def test_hazard_layer_on_a_rotated_grid_matches_world_distances():
    g = OccupancyGrid(np.zeros((60, 80), np.int8), 0.05, (1.0, -2.0, 0.7))
    layer = HazardLayer(g, {"person": 0.5}, robot_radius=0.2, falloff=0.3)
    hx, hy = g.cell_to_world(30, 40)
    costs = layer.update([("person", float(hx) + 0.013, float(hy) - 0.02, 0.1)])
    x, y = g.cell_centres()
    d = np.hypot(x - (hx + 0.013), y - (hy - 0.02))
    assert ((costs >= INSCRIBED) == (d <= 0.8 + 1e-6)).mean() > 0.999
    assert (costs[d > 1.1 + 1e-6] == 0).all()
