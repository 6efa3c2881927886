"""Safe distance near the depth sensor's reach and at the box's floor contact, on analytic
depth scenes: where the bottom edge of a detector box meets the floor, and objects beyond
the reach hidden behind nearer occluders."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.jobs.kinds.perception import distance_settings_from
from inference.camera import floor_points
from inference.distance import (
    METHOD_DEPTH,
    METHOD_FLOOR,
    METHOD_NONE,
    DistanceSettings,
    estimate_distances,
)
from tests.test_geometry_scene import INTR, MOUNT, Panel, render_depth

# the lower-edge crossing test off (and the floor-contact layer rule, which sets aside the
# same occluders when the object's base shows beside them: tests/test_distance_contact.py)
NO_SPILL = DistanceSettings(spill_fraction=1.0, contact_min_samples=0)


def _pixel_box(panel: Panel, others: list[Panel]) -> np.ndarray:
    """A detector's box of `panel`: the half-open pixel ranges [x1, x2) x [y1, y2) of the
    pixels whose centre ray hits it (torchvision's xyxy convention), not its analytic outline."""
    solid = Panel(panel.x, panel.y0, panel.y1, panel.top)
    with_it = render_depth(INTR, MOUNT, [solid, *others])
    without = render_depth(INTR, MOUNT, others)
    hit = np.isfinite(with_it) & ~(np.abs(with_it - without) < 1e-6)
    v, u = np.nonzero(hit)
    return np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], float)


def _metres_per_pixel(box: np.ndarray) -> float:
    """How far the floor contact moves for one pixel row at the box's bottom edge."""
    u = np.array([0.5 * (box[0] + box[2])] * 2)
    p = MOUNT.optical_to_base(floor_points(INTR, MOUNT, u, np.array([box[3], box[3] - 1.0])))
    return float(p[1, 0] - p[0, 0])


def test_glass_floor_contact_is_unbiased_for_pixel_boxes() -> None:
    # A glass door's bottom edge lies inside the box's last pixel row, half a pixel above the
    # box's lower bound on average: the floor contact taken at the bound itself read every
    # glass door about one pixel of floor too near (0.3 m at 10 m).
    errs_px = []
    for x in np.linspace(3.15, 7.15, 9):
        glass = Panel(x=x, y0=-0.6, y1=0.6, top=2.1, glass=True)
        behind = [Panel(x=9.0, y0=-9, y1=9, top=4.0)]
        depth = render_depth(INTR, MOUNT, [glass, *behind])
        box = _pixel_box(glass, behind)
        r = estimate_distances(box[None], ["glass_door"], depth, INTR, MOUNT)
        assert r.method[0] == METHOD_FLOOR
        errs_px.append((r.distance_m[0] - (x - 0.15)) / _metres_per_pixel(box))
    errs_px = np.array(errs_px)
    assert np.all(np.abs(errs_px) <= 0.6)  # within the last row
    assert abs(errs_px.mean()) < 0.3  # and centred on it, not a row below


def _far_scene(x: float, occluded: float):
    """A cabinet front at base x (its foot on the floor), with a pillar 3 m ahead covering
    `occluded` of its box's width, under the sensor's 10 m reach (no return beyond)."""
    far = Panel(x=x, y0=-0.9, y1=0.9, top=1.8)
    w = 1.8 * occluded * (3.15 - 0.15) / (x - 0.15)  # pillar width covering that share
    pillar = Panel(x=3.15, y0=-0.9, y1=-0.9 * (3.15 - 0.15) / (x - 0.15) + w, top=2.5)
    depth = render_depth(INTR, MOUNT, [far, pillar])
    depth[depth > 10.0] = np.nan
    box = _pixel_box(far, [])
    return depth, box


def test_object_at_the_reach_behind_an_occluder_gets_no_distance() -> None:
    # front 10.45 m ahead (optical depth 10.07-10.38 m): its floor contact is at the reach but
    # not past it with the contact's slack, its own pixels have no return, and the 3 m pillar
    # is all the box holds
    depth, box = _far_scene(10.6, occluded=0.45)
    # (the pillar also continues below the box, which alone says it is an occluder; that
    # rule is switched off here to test this one: test_occluder_crossing_the_lower_edge...)
    r = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT, NO_SPILL)
    assert r.method[0] == METHOD_NONE
    assert "beyond reach" in r.reason[0] and "occluder" in r.reason[0]
    assert np.isnan(r.distance_m[0])
    # without the rule the pillar would be its distance
    off = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT,
                             DistanceSettings(reach_empty_fraction=0.0, spill_fraction=1.0))
    assert off.method[0] == METHOD_DEPTH and off.distance_m[0] < 3.5
    # by default: no distance either, the pillar being seen to stand in front of the box
    r = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_NONE and "occluder" in r.reason[0]


def test_object_inside_the_reach_behind_the_same_occluder_keeps_its_depth() -> None:
    depth, box = _far_scene(9.15, occluded=0.45)
    r = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_DEPTH
    assert r.distance_m[0] == pytest.approx(9.0, abs=0.1)


def test_overhead_classes_are_not_judged_by_their_floor_contact() -> None:
    # an escalator's near part can be its underside, overhead of a far floor contact: the
    # same scene keeps what the depth says
    depth, box = _far_scene(10.6, occluded=0.45)
    r = estimate_distances(box[None], ["escalator"], depth, INTR, MOUNT, NO_SPILL)
    assert r.method[0] == METHOD_DEPTH


def test_reach_settings_come_from_job_params() -> None:
    s = distance_settings_from({"reach_empty_fraction": 0.3, "overhead_classes": ["escalator", "staircase"],
                                "spill_fraction": 1.0})
    assert s.reach_empty_fraction == 0.3 and s.overhead_classes == ("escalator", "staircase")
    depth, box = _far_scene(10.6, occluded=0.45)
    r = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT, s)
    # 45 % of the box has a return, over the 30 % asked for: not "mostly without return"
    assert r.method[0] == METHOD_DEPTH


def test_flush_class_behind_an_occluder_uses_its_floor_contact() -> None:
    # an elevator front 5 m ahead, a pillar 1.5 m ahead covering most of its box: for a class
    # whose near part is its floor contact the pillar is an occluder, the contact the answer;
    # a person (who may reach out towards the camera) keeps the depth's answer
    far = Panel(x=5.15, y0=-0.9, y1=0.9, top=2.2)
    pillar = Panel(x=1.65, y0=-0.5, y1=0.25, top=2.5)
    depth = render_depth(INTR, MOUNT, [far, pillar])
    box = _pixel_box(far, [])
    r = estimate_distances(np.stack([box, box]), ["elevator", "person"], depth, INTR, MOUNT, NO_SPILL)
    assert r.method[0] == METHOD_FLOOR and "occluder" in r.reason[0]
    assert r.distance_m[0] == pytest.approx(5.0, abs=0.05)
    assert r.method[1] == METHOD_DEPTH and r.distance_m[1] < 2.0
    s = distance_settings_from({"floor_contact_classes": [], "spill_fraction": 1.0})
    s = dataclasses.replace(s, contact_min_samples=0)
    assert estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT, s).method[0] == METHOD_DEPTH


def test_occluder_crossing_the_lower_edge_is_not_the_object() -> None:
    # The same pillar, standing on the floor in front, continues below the elevator's box
    # (the box outlines the elevator's own pixels; below an object on the floor is floor):
    # that layer is dropped and the elevator's own surface read, for any class.
    far = Panel(x=5.15, y0=-0.9, y1=0.9, top=2.2)
    pillar = Panel(x=1.65, y0=-0.5, y1=0.25, top=2.5)
    depth = render_depth(INTR, MOUNT, [far, pillar])
    box = _pixel_box(far, [])
    r = estimate_distances(np.stack([box, box]), ["person", "furniture"], depth, INTR, MOUNT)
    assert list(r.method) == [METHOD_DEPTH, METHOD_DEPTH]
    # the wall's nearest visible point: beside the pillar's shadow, 0.83 m off the axis
    np.testing.assert_allclose(r.distance_m, np.hypot(5.0, 0.25 * 5.0 / 1.5), atol=0.05)
    off = estimate_distances(box[None], ["person"], depth, INTR, MOUNT, NO_SPILL)
    assert off.distance_m[0] < 2.0  # the pillar, without the rule


def _above_scene(x: float):
    """The upper part of a tall panel at base x seen over a 0.9 m wall 3 m ahead (so its box
    lies above the horizon), with a pole 2 m ahead in front of a sliver of it."""
    far = Panel(x=x, y0=-1.0, y1=1.0, top=4.0)
    others = [Panel(x=3.15, y0=-3, y1=3, top=0.9), Panel(x=2.15, y0=0.1, y1=0.16, top=3.0)]
    depth = render_depth(INTR, MOUNT, [far, *others])
    depth[depth > 10.0] = np.nan
    box = _pixel_box(far, others)
    return depth, box


def test_box_above_the_horizon_mostly_without_return_gets_no_distance() -> None:
    depth, box = _above_scene(12.15)
    u = np.array([0.5 * (box[0] + box[2])])
    assert np.isnan(floor_points(INTR, MOUNT, u, np.array([box[3]]))[0, 2])  # above the horizon
    r = estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_NONE and "above the horizon" in r.reason[0]
    # the pole is all the depth there is; without the rule it would be the distance
    off = estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT,
                             DistanceSettings(above_empty_fraction=0.0, spill_fraction=1.0))
    assert off.method[0] == METHOD_DEPTH and off.distance_m[0] < 2.1
    # the same view of a panel inside the reach reads the panel
    depth, box = _above_scene(6.15)
    r = estimate_distances(box[None], ["elevator"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_DEPTH and r.distance_m[0] == pytest.approx(6.0, abs=0.1)


def test_bad_reach_settings_are_named() -> None:
    from app.jobs.context import JobFailed

    for bad, name in (({"reach_empty_fraction": 1.5}, "reach_empty_fraction"), ({"smooth_q": -1}, "smooth_q"),
                      ({"spill_fraction": 2}, "spill_fraction"), ({"spill_rows_px": -1}, "spill_rows_px"),
                      ({"spill_rounds": -1}, "spill_rounds")):
        with pytest.raises(JobFailed, match=name):
            distance_settings_from(bad)


def _two_occluder_scene(x: float = 12.15):
    """A cabinet front 12 m ahead (beyond the 10 m reach: its own pixels have no return)
    seen past two things standing on the floor in front of it: a pillar 3 m ahead over 45 %
    of its box's width and a pole 2 m ahead over 22 % of it. Two thirds of the box has a
    return, so neither reach rule (box mostly without return) applies."""
    far = Panel(x=x, y0=-1.0, y1=1.0, top=1.8)
    h3, h2 = 3.0 / (x - 0.15), 2.0 / (x - 0.15)  # the box's half-width at 3 m and at 2 m
    pillar = Panel(x=3.15, y0=-h3, y1=-h3 + 0.45 * 2 * h3, top=2.5)
    pole = Panel(x=2.15, y0=h2 - 0.22 * 2 * h2, y1=h2, top=3.0)
    depth = render_depth(INTR, MOUNT, [far, pillar, pole])
    depth[depth > 10.0] = np.nan
    return depth, _pixel_box(far, [])


def test_every_occluder_crossing_the_lower_edge_is_set_aside() -> None:
    # Both the pillar and the narrow pole continue below the box (the box outlines the
    # cabinet's own pixels, below which is floor), so neither is the cabinet: no layer is
    # left, and the cabinet is hidden (no distance) instead of read at the pole's 2 m.
    depth, box = _two_occluder_scene()
    r = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_NONE and "occluder" in r.reason[0]
    assert np.isnan(r.distance_m[0])
    # one round only (the layer taken instead of the pillar is not tested again): the pole
    one = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT, DistanceSettings(spill_rounds=0))
    assert one.method[0] == METHOD_DEPTH and one.distance_m[0] == pytest.approx(2.0, abs=0.1)
    # a narrow occluder crosses only a small share of the lower edge: at 30 % it is kept
    wide = distance_settings_from({"spill_fraction": 0.3})
    assert estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT, wide).distance_m[0] == \
        pytest.approx(2.0, abs=0.1)
    # the same occluders before a cabinet within the reach: its own surface ends at the box's
    # lower edge, so it is read
    depth, box = _two_occluder_scene(6.15)
    r = estimate_distances(box[None], ["furniture"], depth, INTR, MOUNT)
    assert r.method[0] == METHOD_DEPTH and r.distance_m[0] == pytest.approx(6.0, abs=0.1)


def test_every_distance_setting_is_settable_from_a_job() -> None:
    """A job's params reach every DistanceSettings field, cast to the field's type; a value
    that is not one is refused naming the setting."""
    from app.jobs.context import JobFailed
    from inference.distance import DistanceSettings

    s = distance_settings_from({"refine_max_px": "4", "contact_min_samples": 7.0,
                                "contact_region": [0.8, 1.0], "statistic": "contact"})
    assert (s.refine_max_px, s.contact_min_samples, s.contact_region) == (4, 7, (0.8, 1.0))
    names = {f.name for f in dataclasses.fields(DistanceSettings)} - {"zones"}
    defaults = DistanceSettings()
    echo = distance_settings_from({n: getattr(defaults, n) for n in names})
    assert all(getattr(echo, n) == getattr(defaults, n) for n in names)
    with pytest.raises(JobFailed, match="refine_max_px"):
        distance_settings_from({"refine_max_px": "many"})
