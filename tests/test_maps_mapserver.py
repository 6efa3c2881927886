"""map_server / map_saver IO: real maps, pixel rules, row order, round trips, messages."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from maps.errors import MapError
from maps.grid import OccupancyGrid
from maps.mapserver import from_occupancy_grid_msg, load_map, save_map, to_occupancy_grid_msg
from tests.conftest import REALDATA, needs_shared

MAPS = REALDATA / "maps"
TB3 = MAPS / "turtlebot3"


def _write(tmp: Path, pixels: np.ndarray, **yaml_fields) -> Path:
    Image.fromarray(pixels.astype(np.uint8)).save(tmp / "m.pgm")
    fields = {"image": "m.pgm", "resolution": 0.1, "origin": "[1.0, -2.0, 0.0]", "negate": 0,
              "occupied_thresh": 0.65, "free_thresh": 0.196, **yaml_fields}
    (tmp / "m.yaml").write_text("".join(f"{k}: {v}\n" for k, v in fields.items()))
    return tmp / "m.yaml"


def test_pixel_rule_and_row_order(tmp_path):
    # top row: black (occupied), white (free); bottom row: unknown grey, near-white free
    px = np.array([[0, 255], [205, 254]])
    g = load_map(_write(tmp_path, px))
    # row 0 of our array is the LOWEST y = the image's bottom row
    assert g.data.tolist() == [[-1, 0], [100, 0]]
    assert g.origin == (1.0, -2.0, 0.0) and g.resolution == 0.1
    x, y = g.cell_to_world(1, 0)  # the black pixel: top-left, so highest y
    assert (float(x), float(y)) == pytest.approx((1.05, -1.85))


def test_negate_swaps_black_and_white(tmp_path):
    g = load_map(_write(tmp_path, np.array([[0, 255]]), negate=1))
    assert g.data.tolist() == [[0, 100]] and g.meta.negate


def test_scale_mode_interpolates_between_thresholds(tmp_path):
    # occ = 1 - v/255; free .196, occupied .65 -> mid values rint((occ-.196)/.454*100)
    v = np.array([[255, 0, 128, 160]])
    g = load_map(_write(tmp_path, v, mode="scale"))
    mid = [round((1 - p / 255 - 0.196) / (0.65 - 0.196) * 100) for p in (128, 160)]
    assert g.data.tolist() == [[0, 100, *mid]]


def test_raw_mode_keeps_values(tmp_path):
    g = load_map(_write(tmp_path, np.array([[0, 37, 100, 101, 255]]), mode="raw"))
    assert g.data.tolist() == [[0, 37, 100, -1, -1]]


def test_missing_image_names_it(tmp_path):
    y = _write(tmp_path, np.zeros((2, 2)))
    (tmp_path / "m.pgm").unlink()
    with pytest.raises(MapError, match="m.pgm"):
        load_map(y)


def test_bad_fields_are_named(tmp_path):
    with pytest.raises(MapError, match="mode"):
        load_map(_write(tmp_path, np.zeros((2, 2)), mode="fancy"))
    with pytest.raises(MapError, match="free_thresh"):
        load_map(_write(tmp_path, np.zeros((2, 2)), free_thresh=0.9))


@needs_shared
def test_real_turtlebot_maps_load():
    a = load_map(TB3 / "tb3_world_ros2_nav2" / "map.yaml")
    b = load_map(TB3 / "tb3_world_ros1_noetic" / "map.yaml")  # image: ./map.pgm
    assert a.data.shape == b.data.shape == (384, 384)
    assert a.origin == (-10.0, -10.0, 0.0) and a.resolution == 0.05
    assert set(np.unique(a.data)) == {-1, 0, 100}
    assert (a.data != b.data).any()  # two SLAM runs


@needs_shared
def test_absolute_image_path_resolves_beside_yaml_or_names_the_file(tmp_path):
    g = load_map(TB3 / "office_real" / "map_office_raw.yaml")  # image: /home/logbot/...
    assert g.data.shape == (384, 384) and g.meta.image.parent == TB3 / "office_real"
    shutil.copy(TB3 / "office_real" / "map_office_raw.yaml", tmp_path / "alone.yaml")
    with pytest.raises(MapError, match="/home/logbot/catkin_ws/src/maps/map_office_raw.pgm"):
        load_map(tmp_path / "alone.yaml")


@needs_shared
def test_201_grey_levels_in_scale_mode(tmp_path):
    src = TB3 / "office_real"
    shutil.copy(src / "map_office.pgm", tmp_path / "map_office.pgm")
    text = (src / "map_office.yaml").read_text().replace(
        "/home/logbot/catkin_ws/src/maps/map_office.pgm", "map_office.pgm")
    (tmp_path / "scale.yaml").write_text(text + "mode: scale\n")
    tri = load_map(src / "map_office.yaml")
    sc = load_map(tmp_path / "scale.yaml")
    assert sc.meta.mode == "scale" and tri.meta.mode == "trinary"
    px = np.asarray(Image.open(src / "map_office.pgm"))
    assert len(np.unique(px)) == 201
    # scale keeps the in-between levels that trinary calls unknown
    assert len(np.unique(sc.data)) > 3 and set(np.unique(tri.data)) <= {-1, 0, 100}
    same = (tri.data != -1)
    assert (sc.data[same] == tri.data[same]).all()


@needs_shared
def test_real_map_round_trip_is_exact(tmp_path):
    g = load_map(TB3 / "tb3_world_ros2_nav2" / "map.yaml")
    out = save_map(g, tmp_path / "copy.yaml")
    again = load_map(out)
    assert np.array_equal(again.data, g.data) and again.origin == g.origin
    assert again.resolution == g.resolution
    # map_saver's trinary pixels: the original file's bytes come back
    assert np.array_equal(np.asarray(Image.open(out.with_suffix(".pgm"))),
                          np.asarray(Image.open(TB3 / "tb3_world_ros2_nav2" / "map.pgm")))


@pytest.mark.parametrize("mode", ["raw", "scale"])
def test_round_trip_exact_for_all_levels(tmp_path, mode):
    rng = np.random.default_rng(3)
    data = rng.integers(-1, 101, size=(17, 23)).astype(np.int8)
    g = OccupancyGrid(data, 0.05, (0.5, -1.25, 0.3))
    # scale mode is exact when the thresholds span [0, 1] (the saver writes them in the YAML)
    out = save_map(g, tmp_path / "m.yaml", mode=mode, free_thresh=0.0, occupied_thresh=1.0)
    back = load_map(out)
    assert np.array_equal(back.data, data) and back.meta.mode == mode
    assert back.origin == pytest.approx(g.origin)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.floats(-math.pi, math.pi), st.floats(0.01, 1.0))
def test_occupancy_grid_msg_round_trip(h, w, yaw, res):
    data = np.random.default_rng(h * 10 + w).integers(-1, 101, size=(h, w)).astype(np.int8)
    g = OccupancyGrid(data, res, (1.5, -2.0, yaw))
    msg = to_occupancy_grid_msg(g)
    assert msg["data"].dtype == np.int8 and msg["info"]["width"] == w
    back = from_occupancy_grid_msg(msg)
    assert np.array_equal(back.data, data)
    assert back.origin[2] == pytest.approx(yaw, abs=1e-9) and back.resolution == res


def test_msg_with_wrong_size_is_refused():
    msg = to_occupancy_grid_msg(OccupancyGrid(np.zeros((2, 3)), 0.1))
    msg["data"] = msg["data"][:-1]
    with pytest.raises(MapError, match="data"):
        from_occupancy_grid_msg(msg)
