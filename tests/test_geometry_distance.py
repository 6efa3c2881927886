"""Safe distance per box on analytic depth scenes: robust statistics, no-distance reasons, the
glass floor-plane fallback and the zones."""

from __future__ import annotations

import numpy as np
import pytest

from inference.camera import CameraMount
from inference.depth_layers import robust_depth
from inference.distance import (
    METHOD_DEPTH,
    METHOD_FLOOR,
    METHOD_NONE,
    DistanceError,
    DistanceSettings,
    ZoneSettings,
    estimate_distances,
    zones_for,
)
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth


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
    pct = estimate_distances(box[None], ["furniture"], clutter, INTR, MOUNT,
                             DistanceSettings(statistic="percentile", percentile=10))
    contact = estimate_distances(box[None], ["furniture"], clutter, INTR, MOUNT)  # the default
    assert contact.point_base[0, 0] == pytest.approx(3.15, abs=0.05)
    assert lay.point_base[0, 0] == pytest.approx(3.15, abs=0.05)
    assert pct.point_base[0, 0] < 1.5  # the low percentile is what the bin sets


def test_floor_extended_classes_are_read_where_they_start() -> None:
    # a flight of 10 risers rising away from the robot, first riser 2.0 m ahead of the camera
    risers = [Panel(x=2.15 + 0.28 * i, y0=-0.6, y1=0.6, top=0.18 * (i + 1)) for i in range(10)]
    depth = render_depth(INTR, MOUNT, risers)
    boxes = np.stack([panel_box(INTR, MOUNT, p) for p in risers])
    box = np.array([boxes[:, 0].min(), boxes[:, 1].min(), boxes[:, 2].max(), boxes[:, 3].max()])
    pct = DistanceSettings(statistic="percentile")
    stairs = estimate_distances(box[None], ["staircase"], depth, INTR, MOUNT, pct)
    as_furniture = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT, pct)
    assert stairs.distance_m[0] == pytest.approx(2.0, abs=0.1)
    assert as_furniture.distance_m[0] > stairs.distance_m[0] + 0.2  # the centre is up the flight
    # the default reads the whole box against its floor contact: right for any class
    for cls in ("staircase", "furniture"):
        r = estimate_distances(box[None], [cls], depth, INTR, MOUNT)
        assert r.distance_m[0] == pytest.approx(2.0, abs=0.05)


# --- occluders and partly seen objects (the default "contact" statistic) -----------------------


def _occluded_scene(occ_y: tuple[float, float], occ_x: float = 1.65):
    """A 1.2 m wide cabinet front 3.0 m ahead of the camera with a person-sized panel nearer,
    standing on the floor in front of part of it; the box is the cabinet's (its visible
    extent, as a labeller or detector draws it)."""
    far = Panel(x=3.15, y0=-0.6, y1=0.6, top=1.0)
    occ = Panel(x=occ_x, y0=occ_y[0], y1=occ_y[1], top=1.7)
    return render_depth(INTR, MOUNT, [far, occ]), panel_box(INTR, MOUNT, far)


@pytest.mark.parametrize("occ_y", [(-0.15, 0.15), (-0.2, 0.2), (0.0, 0.4), (-0.6, -0.2)])
def test_occluder_inside_the_box_does_not_set_the_distance(occ_y) -> None:
    # a person 1.5 m away covers a third to two thirds of the cabinet's box
    depth, box = _occluded_scene(occ_y)
    r = estimate_distances(box[None], ["display_cabinet"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_DEPTH
    assert r.distance_m[0] == pytest.approx(3.0, abs=0.05)  # the cabinet, not the person
    assert r.point_base[0, 0] == pytest.approx(3.15, abs=0.05)
    assert -0.65 <= r.point_base[0, 1] <= 0.65  # a point on the cabinet's front
    if occ_y[0] < 0 < occ_y[1]:  # what the old low percentile of the inner region said
        pct = estimate_distances(box[None], ["display_cabinet"], depth, INTR, MOUNT,
                                 DistanceSettings(statistic="percentile"))
        assert pct.distance_m[0] < 2.0


def test_occluder_wider_than_half_the_box_and_noise() -> None:
    depth, box = _occluded_scene((-0.2, 0.2), occ_x=1.9)  # ~57 % of the box's width is the occluder
    rng = np.random.default_rng(7)
    noisy = depth + rng.normal(0, 0.0025, depth.shape).astype(np.float32) * depth**2
    noisy[rng.random(depth.shape) < 0.2] = np.nan
    r = estimate_distances(box[None], ["furniture"], noisy, INTR, MOUNT)
    assert r.distance_m[0] == pytest.approx(3.0, abs=0.08)


def test_floor_and_background_inside_the_box_are_not_the_object() -> None:
    # a narrow post on the floor, its box widened by 40 % (a loose detector box): the floor
    # and the wall behind fill most of it, and the wall's range is well inside the box
    post = Panel(x=2.15, y0=-0.1, y1=0.1, top=1.2)
    wall = Panel(x=4.15, y0=-3, y1=3, top=3.0)
    depth = render_depth(INTR, MOUNT, [post, wall])
    box = panel_box(INTR, MOUNT, post)
    w = box[2] - box[0]
    loose = box + np.array([-0.2 * w, -10, 0.2 * w, 0])
    r = estimate_distances(np.stack([box, loose]), ["furniture", "furniture"], depth, INTR, MOUNT)
    assert np.allclose(r.distance_m, 2.0, atol=0.05)


def test_box_cut_by_the_image_border_takes_the_nearest_layer() -> None:
    # bottom edge at the image border: no floor contact to check against; the nearest
    # substantial layer (the safe side) is taken
    near = Panel(x=0.95, y0=-0.4, y1=0.4, top=1.0)
    depth = render_depth(INTR, MOUNT, [near, Panel(x=3.15, y0=-2, y1=2, top=2.0)])
    box = panel_box(INTR, MOUNT, near)
    box[3] = INTR.height
    box[[0, 2]] = np.clip(box[[0, 2]], 0, INTR.width)
    r = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT)
    assert np.isnan(r.floor_range_m[0]) and r.method[0] == METHOD_DEPTH
    assert r.distance_m[0] == pytest.approx(0.8, abs=0.05)


def test_glass_with_a_person_in_front_uses_the_floor_contact() -> None:
    glass = Panel(x=3.15, y0=-0.6, y1=0.6, top=2.0, glass=True)
    person = Panel(x=1.65, y0=-0.2, y1=0.2, top=1.7)
    depth = render_depth(INTR, MOUNT, [glass, person, Panel(x=7.0, y0=-5, y1=5, top=3.0)])
    box = panel_box(INTR, MOUNT, glass)
    box[[1, 3]] = np.clip(box[[1, 3]], 0, INTR.height)
    r = estimate_distances(box[None], ["glass_door"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_FLOOR and "occluder in front of the glass" in r.reason[0]
    assert r.distance_m[0] == pytest.approx(3.0, abs=0.05)


def test_box_above_the_horizon_takes_the_farthest_layer() -> None:
    # a wall 6 m away seen only above a 0.6 m partition 1.5 m away: the wall's box ends above
    # the horizon (its foot is hidden), and a pole 3 m away stands in front of part of it
    wall = Panel(x=6.15, y0=-1.0, y1=1.0, top=3.0)
    partition = Panel(x=1.65, y0=-3.0, y1=3.0, top=0.6)
    pole = Panel(x=3.15, y0=-0.15, y1=0.15, top=3.0)
    depth = render_depth(INTR, MOUNT, [wall, partition, pole], floor=True)
    from inference.distance import range_factor

    on_wall = np.abs(depth * range_factor(INTR, MOUNT) - 6.0) < 0.05
    v, u = np.nonzero(on_wall)
    box = np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], float)
    r = estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT)
    assert np.isnan(r.floor_range_m[0])  # the bottom edge's ray never meets the floor
    assert r.method[0] == METHOD_DEPTH and r.distance_m[0] == pytest.approx(6.0, abs=0.08)


def test_glass_near_the_horizon_gives_no_made_up_floor_distance() -> None:
    # a glass door 20 m ahead: depth reads the wall behind it, and its floor contact is a few
    # pixels below the horizon, where one pixel is over a metre of floor: no distance, a reason
    glass = Panel(x=20.15, y0=-1.0, y1=1.0, top=2.2, glass=True)
    depth = render_depth(INTR, MOUNT, [glass, Panel(x=26.0, y0=-9, y1=9, top=4.0)])
    box = panel_box(INTR, MOUNT, glass)
    near = Panel(x=4.15, y0=-1.0, y1=1.0, top=2.2, glass=True)
    box_near = panel_box(INTR, MOUNT, near)
    depth_near = render_depth(INTR, MOUNT, [near, Panel(x=8.0, y0=-9, y1=9, top=4.0)])
    r = estimate_distances(box[None], ["glass_door"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_NONE and "too far to measure" in r.reason[0]
    assert np.isnan(r.distance_m[0])
    r = estimate_distances(box_near[None], ["glass_door"], depth_near, INTR, MOUNT)
    assert r.method[0] == METHOD_FLOOR and r.distance_m[0] == pytest.approx(4.0, abs=0.05)


def test_object_beyond_the_depth_reach_gets_no_distance_not_its_occluders() -> None:
    # an elevator front 11 m ahead, past the sensor's 10 m reach (no return from it), with a
    # person 3 m away covering a fifth of its box: the depth in the box is the person only
    far = Panel(x=11.15, y0=-0.9, y1=0.9, top=2.2)
    person = Panel(x=3.15, y0=-0.05, y1=0.05, top=1.7)
    depth = render_depth(INTR, MOUNT, [far, person], floor=True)
    depth[depth > 10.0] = np.nan  # the sensor's reach
    box = panel_box(INTR, MOUNT, far)
    r = estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_NONE and "beyond the depth sensor's 10 m reach" in r.reason[0]
    assert np.isnan(r.distance_m[0])
    assert r.floor_range_m[0] == pytest.approx(11.0, abs=0.4)  # where its contact says it is
    # the same box without the rule (and without the lower-edge crossing test, which also
    # sees the person stand in front: tests/test_distance_reach.py) reads the person
    old = estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT,
                             DistanceSettings(depth_max_m=1e9, spill_fraction=1.0))
    assert old.distance_m[0] < 5.0
    crossing = estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT, DistanceSettings(depth_max_m=1e9))
    assert crossing.method[0] == METHOD_NONE and "occluder" in crossing.reason[0]


def test_boxes_are_clipped_on_a_copy_and_classes_matched_by_name() -> None:
    """A box reaching past the image is clipped for the estimate, not in the caller's array;
    class lists (glass, overhead, ...) match boxes by name, for all boxes or some rows."""
    from inference.distance import _Classes

    wall = Panel(x=2.15, y0=-0.4, y1=0.4, top=1.8)
    depth = render_depth(INTR, MOUNT, [wall])
    box = panel_box(INTR, MOUNT, wall)
    boxes = np.array([[box[0] - 50.0, box[1], box[2], box[3] + 2000.0], box], np.float64)
    given = boxes.copy()
    r = estimate_distances(boxes, ["elevator", "elevator"], depth, INTR, MOUNT)
    assert np.array_equal(boxes, given)
    assert r.method[1] == METHOD_DEPTH
    c = _Classes(["person", "glass_door", "person", "escalator"])
    assert c.member(("glass_door", "display_cabinet")).tolist() == [False, True, False, False]
    assert c.member(("person",), np.array([2, 3])).tolist() == [True, False]
    assert c.member(()).tolist() == [False] * 4 and c.member(("nothing",)).sum() == 0
