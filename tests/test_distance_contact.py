"""The layer at the box's floor contact: an object standing on the floor is at its floor
contact, so where the layer the estimator took lies far in front of that contact (an occluder
that does not reach the floor: a hanging sign, a table top, a railing) and the box holds a
surface at the contact itself (the object's base, seen below the occluder), that surface is
the object. Scenes are analytic (tests/test_geometry_scene.py), depth known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from inference.distance import METHOD_DEPTH, DistanceSettings, estimate_distances, range_factor
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth


def _hanging_occluder(obj: Panel, occ_range: float, visible_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The object panel with a floating occluder at horizontal range `occ_range` covering the
    whole box except its lowest `visible_rows` pixel rows (it does not reach the floor, so it
    does not continue below the box). Returns depth (optical metres) and the object's box."""
    d = render_depth(INTR, MOUNT, [obj])
    box = panel_box(INTR, MOUNT, obj)
    x1, y1, x2, y2 = int(np.floor(box[0])), int(np.floor(box[1])), int(np.ceil(box[2])), int(np.ceil(box[3]))
    rf = range_factor(INTR, MOUNT)
    rows = slice(max(y1 - 5, 0), y2 - visible_rows)
    cols = slice(max(x1 - 20, 0), min(x2 + 20, INTR.width))
    d[rows, cols] = occ_range / rf[rows, cols]
    return d, box


@pytest.mark.parametrize("cls", ["staircase", "furniture", "person"])
def test_object_base_below_a_hanging_occluder_is_read_at_the_contact(cls: str) -> None:
    obj = Panel(x=6.15, y0=-0.6, y1=0.6, top=1.6)
    d, box = _hanging_occluder(obj, 2.0, 22)
    got = estimate_distances(box[None], [cls], d, INTR, MOUNT)
    old = estimate_distances(box[None], [cls], d, INTR, MOUNT,
                             DistanceSettings(contact_min_samples=0, layer_weights=None))
    # 22 px of the base show below it: ~6 % of the grid, under the 10 % a layer needs to be
    # "large", so without the rule (nor the learned layer choice) the occluder (a large layer
    # in front) is taken for it
    assert old.range_m[0] == pytest.approx(2.0, abs=0.05)
    assert got.method[0] == METHOD_DEPTH
    assert got.distance_m[0] == pytest.approx(6.0, abs=0.05)


def test_no_surface_at_the_contact_keeps_the_layer_in_front() -> None:
    # the occluder hides the whole box: nothing at the contact, so the rule does not apply
    # and the estimator says what it said before (the reach rules and the like decide)
    obj = Panel(x=6.15, y0=-0.6, y1=0.6, top=1.6)
    d, box = _hanging_occluder(obj, 2.0, 0)
    got = estimate_distances(box[None], ["furniture"], d, INTR, MOUNT)
    old = estimate_distances(box[None], ["furniture"], d, INTR, MOUNT, DistanceSettings(contact_min_samples=0))
    np.testing.assert_array_equal(got.range_m, old.range_m)


def test_overhead_classes_keep_their_near_part() -> None:
    # an escalator's underside can rise toward the camera above a far floor contact: depth in
    # front of the contact may be its own, so the rule leaves it alone
    obj = Panel(x=6.15, y0=-0.6, y1=0.6, top=1.6)
    d, box = _hanging_occluder(obj, 2.0, 22)
    rules = estimate_distances(box[None], ["escalator"], d, INTR, MOUNT, DistanceSettings(layer_weights=None))
    assert rules.range_m[0] == pytest.approx(2.0, abs=0.05)
    # the learned layer choice sees the occluder continue past the box's top and sides (an
    # escalator's underside does not: the box outlines it) and takes the base behind it
    got = estimate_distances(box[None], ["escalator"], d, INTR, MOUNT)
    assert got.range_m[0] == pytest.approx(6.0, abs=0.05)


def test_contact_min_samples_must_not_be_negative() -> None:
    from inference.distance import DistanceError

    with pytest.raises(DistanceError, match="contact_min_samples"):
        DistanceSettings(contact_min_samples=-1)
