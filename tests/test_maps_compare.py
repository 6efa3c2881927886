"""SLAM map comparison: known shifts give RMSE ~ k * resolution before the rigid fit and ~0
after; the two real TurtleBot3 SLAM runs of one world compare as close but not identical."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from maps.compare import CompareOptions, compare_maps, resample_to, write_difference_png
from maps.grid import OccupancyGrid
from maps.mapserver import load_map
from tests.conftest import REALDATA, needs_shared

TB3 = REALDATA / "maps" / "turtlebot3"


def _box_world(res=0.05):
    """Walls of a room and a pillar: occupied lines in both directions."""
    d = np.zeros((120, 140), np.int8)
    d[10, 10:130] = d[110, 10:130] = 100
    d[10:111, 10] = d[10:111, 130] = 100
    d[50:60, 60:75] = 100
    return OccupancyGrid(d, res, (-2.0, -1.0, 0.0))


def _shift(g, k):
    d = np.full_like(g.data, -1)
    d[:, k:] = g.data[:, :-k]
    return g.with_data(d)


def test_identical_maps_compare_perfectly():
    g = _box_world()
    c = compare_maps(g, g)
    assert c.rmse_gt_to_other == 0.0 and c.rmse_other_to_gt == 0.0
    assert c.occupied_iou == 1.0 and c.free_iou == 1.0


@pytest.mark.parametrize("k", [2, 5])
def test_known_shift_before_and_after_rigid_fit(k):
    g = _box_world()
    s = _shift(g, k)
    before = compare_maps(g, s)
    # the cross walls move k cells; walls along the shift barely: RMSE between k*res/2 and k*res
    assert 0.5 * k * g.resolution < before.rmse_gt_to_other <= k * g.resolution + 1e-9
    assert before.occupied_iou < 0.5
    after = compare_maps(g, s, CompareOptions(rigid=True, max_rotation=2.0))
    assert after.rmse_gt_to_other < 0.25 * g.resolution and after.rmse_other_to_gt < 0.25 * g.resolution
    assert after.transform[0] == pytest.approx(-k * g.resolution, abs=0.3 * g.resolution)
    assert after.occupied_iou > 0.95


def test_different_resolution_and_origin_are_aligned_by_resampling():
    g = _box_world(0.05)
    # the same world at 0.025 m/cell with the origin one coarse cell further left
    fine = np.repeat(np.repeat(g.data, 2, axis=0), 2, axis=1)
    pad = np.full((fine.shape[0], 2), 0, np.int8)
    other = OccupancyGrid(np.hstack([pad, fine]), 0.025, (-2.05, -1.0, 0.0))
    assert np.array_equal(resample_to(other, g).data, g.data)
    assert compare_maps(g, other).rmse == 0.0


def test_difference_png(tmp_path):
    g = _box_world()
    c = compare_maps(g, _shift(g, 3))
    out = write_difference_png(tmp_path / "diff.png", g, c.aligned)
    img = np.asarray(Image.open(out))
    assert img.shape == g.data.shape + (3,)
    red = (img == (220, 30, 30)).all(axis=2)
    blue = (img == (30, 60, 220)).all(axis=2)
    assert red.sum() > 0 and blue.sum() > 0
    # first image row is the map's top (highest y): the top wall (row 110) is 9 rows from the top
    assert (img[9, 20:120] != (255, 255, 255)).any(axis=1).all()


@needs_shared
def test_two_turtlebot_slam_runs():
    a = load_map(TB3 / "tb3_world_ros2_nav2" / "map.yaml")
    b = load_map(TB3 / "tb3_world_ros1_noetic" / "map.yaml")
    c = compare_maps(a, b)
    # same world, different SLAM runs: close (a few cm) but not the same cells
    assert 0.0 < c.rmse_gt_to_other < 0.1 and 0.0 < c.rmse_other_to_gt < 0.1
    assert 0.5 < c.occupied_iou < 0.95 and c.free_iou > 0.9
    shifted = compare_maps(a, _shift(b, 6))
    assert shifted.rmse > 2 * c.rmse
