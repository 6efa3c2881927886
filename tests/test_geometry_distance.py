"""Safe distance per box on analytic depth scenes: robust statistics, no-distance reasons, the
glass floor-plane fallback and the zones."""

from __future__ import annotations

import numpy as np
import pytest

from inference.camera import CameraMount, Intrinsics
from inference.distance import (
    METHOD_DEPTH,
    METHOD_FLOOR,
    METHOD_NONE,
    DistanceError,
    DistanceSettings,
    ZoneSettings,
    estimate_distances,
    robust_depth,
    zones_for,
)
from tests.test_geometry_scene import Panel, panel_box, render_depth

INTR = Intrinsics.d435i()
MOUNT = CameraMount(height=0.5, pitch=np.deg2rad(10), forward=0.15)


def test_robust_depth_equals_numpy_percentile_of_valid_samples() -> None:
    rng = np.random.default_rng(0)
    s = rng.uniform(0.5, 5, (50, 40))
    s[rng.random(s.shape) < 0.3] = np.nan
    s[3] = np.nan
    for q in (0, 10, 20, 50, 100):
        val, n = robust_depth(s.copy(), q)
        for i in range(50):
            row = s[i][np.isfinite(s[i])]
            assert n[i] == row.size
            if row.size:
                assert val[i] == pytest.approx(np.percentile(row, q), abs=1e-12)
            else:
                assert np.isnan(val[i])


def test_wall_distance_robust_to_outliers_and_dropouts() -> None:
    wall = Panel(x=2.15, y0=-0.4, y1=0.4, top=1.8)
    depth = render_depth(INTR, MOUNT, [wall])
    box = panel_box(INTR, MOUNT, wall)
    rng = np.random.default_rng(4)
    noisy = depth.copy()
    noisy[rng.random(depth.shape) < 0.4] = np.nan  # 40 % dropouts
    spikes = rng.random(depth.shape) < 0.04  # 4 % near spikes (dust, flying pixels)
    noisy[spikes] = 0.35
    noisy[rng.random(depth.shape) < 0.05] = 9.0  # 5 % far outliers
    for statistic in ("percentile", "median"):
        r = estimate_distances(box[None], ["elevator"], noisy, INTR, MOUNT, DistanceSettings(statistic=statistic))
        assert r.method[0] == METHOD_DEPTH
        # true horizontal distance from the camera to the wall: 2.15 - 0.15 = 2.0 m
        assert r.distance_m[0] == pytest.approx(2.0, abs=0.02)
        assert r.point_base[0, 0] == pytest.approx(2.15, abs=0.02)
        assert r.clearance_m[0] == pytest.approx(2.15 - 0.3, abs=0.03)
        assert r.zone[0] == "green"


def test_too_few_valid_pixels_gives_no_distance_with_reason() -> None:
    wall = Panel(x=1.5, y0=-0.3, y1=0.3, top=1.5)
    depth = render_depth(INTR, MOUNT, [wall])
    box = panel_box(INTR, MOUNT, wall)
    depth[np.random.default_rng(5).random(depth.shape) < 0.995] = np.nan
    r = estimate_distances(np.stack([box, box]), ["furniture", "staircase"], depth, INTR, MOUNT)
    assert list(r.method) == [METHOD_NONE, METHOD_NONE]
    assert "too few valid depth pixels" in r.reason[0]
    assert np.isnan(r.distance_m).all() and list(r.zone) == ["unknown", "unknown"]
    row = r.row(0)
    assert row["distance_m"] is None and row["distance_method"] == "none" and row["distance_reason"]


def test_glass_door_falls_back_to_floor_contact() -> None:
    glass = Panel(x=1.65, y0=-0.5, y1=0.5, top=2.0, glass=True)
    back = Panel(x=6.0, y0=-4, y1=4, top=3.0)
    depth = render_depth(INTR, MOUNT, [glass, back])  # depth sees the back wall through the glass
    box = panel_box(INTR, MOUNT, glass)
    boxes = np.stack([box, box, box])
    r = estimate_distances(boxes, ["glass_door", "display_cabinet", "elevator"], depth, INTR, MOUNT)
    assert list(r.method[:2]) == [METHOD_FLOOR, METHOD_FLOOR]
    assert "through glass" in r.reason[0]
    assert r.distance_m[0] == pytest.approx(1.5, abs=0.03)  # 1.65 - 0.15 camera offset
    assert abs(r.point_base[0, 2]) < 1e-9  # on the floor
    assert r.range_m[0] > 2.5  # what the depth said (floor and wall behind), kept
    # an opaque class is taken at its word: the depth behind is all there is
    assert r.method[2] == METHOD_DEPTH and r.distance_m[2] > 2.5


def test_glass_with_no_returns_uses_floor_and_cut_box_does_not() -> None:
    glass = Panel(x=1.2, y0=-0.5, y1=0.5, top=2.0, glass=True)
    depth = render_depth(INTR, MOUNT, [glass], floor=True)
    box = panel_box(INTR, MOUNT, glass)
    depth[int(box[1]) : int(box[3]) - 5, :] = np.nan  # glass: no returns at all in the box
    cut = box.copy()
    cut[3] = INTR.height  # bottom edge at the image border: contact not visible
    r = estimate_distances(np.stack([box, cut]), ["glass_door", "glass_door"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_FLOOR and r.distance_m[0] == pytest.approx(1.05, abs=0.03)
    assert r.method[1] == METHOD_NONE and "not on the floor" in r.reason[1]


def test_zones_from_footprint_edge() -> None:
    z = zones_for(np.array([0.1, 0.499, 0.5, 0.99, 1.0, 3.0, np.nan]))
    assert list(z) == ["red", "red", "yellow", "yellow", "green", "green", "unknown"]
    custom = zones_for(np.array([0.7, 1.2]), ZoneSettings(red_m=0.8, yellow_m=1.5))
    assert list(custom) == ["red", "yellow"]
    # a wall 0.9 m ahead of the base origin is 0.6 m from a 0.3 m footprint: yellow
    wall = Panel(x=0.9, y0=-0.3, y1=0.3, top=1.2)
    mount = CameraMount(height=0.5, pitch=np.deg2rad(25), forward=0.15)
    r = estimate_distances(panel_box(INTR, mount, wall)[None], ["furniture"],
                           render_depth(INTR, mount, [wall]), INTR, mount)
    assert r.clearance_m[0] == pytest.approx(0.6, abs=0.03) and r.zone[0] == "yellow"


def test_vectorised_equals_one_box_at_a_time_and_bearing() -> None:
    panels = [Panel(x=2.0 + i * 0.5, y0=-0.9 + 0.6 * i, y1=-0.6 + 0.6 * i, top=1.0) for i in range(4)]
    depth = render_depth(INTR, MOUNT, panels)
    boxes = np.stack([panel_box(INTR, MOUNT, p) for p in panels])
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, 640)
    classes = ["furniture", "person", "staircase", "elevator"]
    r = estimate_distances(boxes, classes, depth, INTR, MOUNT)
    for i in range(4):
        one = estimate_distances(boxes[i : i + 1], classes[i : i + 1], depth, INTR, MOUNT)
        assert one.row(0) == r.row(i)
    # bearing: panels to the right (negative y) have negative bearing, left positive
    assert r.bearing[0] < 0 < r.bearing[3]
    assert np.all(np.abs(r.point_base[:, 0] - [p.x for p in panels]) < 0.03)


def test_bad_input_is_named() -> None:
    d = np.full((480, 640), 2.0, np.float32)
    with pytest.raises(DistanceError, match="box 1 .* is empty"):
        estimate_distances(np.array([[0, 0, 10, 10], [5, 5, 5, 9]]), ["a", "b"], d, INTR, MOUNT)
    with pytest.raises(DistanceError, match="does not match intrinsics"):
        estimate_distances(np.zeros((0, 4)), [], d[:100], INTR, MOUNT)
    with pytest.raises(DistanceError, match="statistic"):
        DistanceSettings(statistic="mean")
    r = estimate_distances(np.zeros((0, 4)), [], d, INTR, MOUNT)
    assert len(r) == 0


def test_points_map_feed_the_tracker() -> None:
    from inference.camera import Pose2D
    from inference.tracking import Tracker, TrackerSettings

    wall = Panel(x=2.15, y0=-0.4, y1=0.4, top=1.8)
    depth = render_depth(INTR, MOUNT, [wall])
    r = estimate_distances(panel_box(INTR, MOUNT, wall)[None], ["elevator"], depth, INTR, MOUNT)
    pose = Pose2D(5.0, -1.0, np.pi)
    pm = r.points_map(pose)
    assert pm[0, 0] == pytest.approx(5.0 - 2.15, abs=0.03)  # facing -x
    tr = Tracker(TrackerSettings(confirm_hits=1))
    tr.step(pm[:, :2], ["elevator"])
    assert tr.tracks()[0].x == pytest.approx(pm[0, 0])


def test_layer_statistic_ignores_small_nearer_things() -> None:
    wall = Panel(x=3.15, y0=-0.6, y1=0.6, top=2.0)
    depth = render_depth(INTR, MOUNT, [wall])
    box = panel_box(INTR, MOUNT, wall)
    box[[1, 3]] = np.clip(box[[1, 3]], 0, 480)
    clutter = depth.copy()
    x1, y1, x2, y2 = box.astype(int)
    cx, cy = (x1 + x2) // 2, (y1 + y2) // 2
    hw, hh = (x2 - x1) // 4, (y2 - y1) // 4  # the inner region
    clutter[cy - hh : cy + hh, cx - hw : cx - hw + (2 * hw) // 7] = 1.2  # ~14 % of it: a bin in front
    lay = estimate_distances(box[None], ["furniture"], clutter, INTR, MOUNT, DistanceSettings(statistic="layer"))
    pct = estimate_distances(box[None], ["furniture"], clutter, INTR, MOUNT, DistanceSettings(percentile=10))
    assert lay.point_base[0, 0] == pytest.approx(3.15, abs=0.05)
    assert pct.point_base[0, 0] < 1.5  # the low percentile is what the bin sets


def test_floor_extended_classes_are_read_where_they_start() -> None:
    # a flight of 10 risers rising away from the robot, first riser 2.0 m ahead of the camera
    risers = [Panel(x=2.15 + 0.28 * i, y0=-0.6, y1=0.6, top=0.18 * (i + 1)) for i in range(10)]
    depth = render_depth(INTR, MOUNT, risers)
    boxes = np.stack([panel_box(INTR, MOUNT, p) for p in risers])
    box = np.array([boxes[:, 0].min(), boxes[:, 1].min(), boxes[:, 2].max(), boxes[:, 3].max()])
    stairs = estimate_distances(box[None], ["staircase"], depth, INTR, MOUNT)
    as_furniture = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT)
    assert stairs.distance_m[0] == pytest.approx(2.0, abs=0.1)
    assert as_furniture.distance_m[0] > stairs.distance_m[0] + 0.2  # the centre is up the flight
