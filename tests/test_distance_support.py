"""An object standing on a desk, table or shelf (inference.distance: the support test,
`inference.depth_layers.support_below`): the top it stands on meets its box's lower edge at
the object's own range, so its surface seems to continue below the box, which the spill test
took for an occluder standing in front (no distance). Checked on a real Kinect frame (TUM:
a dice and a book on an office desk, read within 0.15 m of a patch of their own pixels), on
ray-cast scenes with a horizontal table top (an object on it read within a few cm; an upright
occluder in front crossing the box's lower edge still set aside; a box holding only the top
still hidden), and the kernel's compiled and plain-Python runs give the same marks."""

from __future__ import annotations

import numpy as np
import pytest

from inference.camera import CameraMount, Intrinsics, backproject, pixel_rays
from inference.depth import read_depth_png
from inference.depth_layers import HAVE_NUMBA, support_below
from inference.distance import (
    DistanceSettings,
    estimate_distances,
    range_factor,
    rise_factor,
)
from inference.distance.geometry import read_frame
from inference.distance.grid_read import below_edge_ranges
from inference.floor_fit import fit_floor
from tests.conftest import REALDATA, needs_shared
from tests.test_geometry_scene import INTR, Panel, panel_box, render_depth

TUM = REALDATA / "rgbd/open3d_testdata/RGBD/other_formats"
HIDDEN = "the depth in the box is an occluder (its surface continues below the box's lower edge)"
# a camera looking down on a table, as a robot's head camera or a hand-held one does
MOUNT = CameraMount(height=1.2, pitch=np.deg2rad(30.0))
TABLE_Z, TABLE_X = 0.75, (0.9, 1.8)  # table top height and its extent ahead (base x)
OBJ_X, OBJ_Y, OBJ_TOP = 1.2, (-0.1, 0.1), 1.0  # the object's upright front face on the table


def _scene(occluder: Panel | None = None, with_object: bool = True, seed: int = 1) -> np.ndarray:
    """Floor, a horizontal table top (z = TABLE_Z over TABLE_X, |y| < 0.4) and on it an upright
    face (x = OBJ_X, y in OBJ_Y, z from TABLE_Z to OBJ_TOP), ray-cast per pixel; an optional
    upright panel standing on the floor in front; 5 mm of depth noise."""
    depth = render_depth(INTR, MOUNT, [occluder] if occluder else []).astype(float)
    v, u = np.mgrid[0:INTR.height, 0:INTR.width].astype(float)
    rb = pixel_rays(INTR, u, v) @ MOUNT.rotation_base_optical().T
    cam = MOUNT.translation()
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (TABLE_Z - cam[2]) / rb[..., 2]  # where each ray meets the table's plane
        top = (t > 0) & (cam[0] + t * rb[..., 0] >= TABLE_X[0]) & (cam[0] + t * rb[..., 0] <= TABLE_X[1]) \
            & (np.abs(cam[1] + t * rb[..., 1]) < 0.4)
        depth = np.where(top & ~(t > np.nan_to_num(depth, nan=np.inf)), t, depth)
        if with_object:
            s = (OBJ_X - cam[0]) / rb[..., 0]
            y, z = cam[1] + s * rb[..., 1], cam[2] + s * rb[..., 2]
            face = (s > 0) & (y >= OBJ_Y[0]) & (y <= OBJ_Y[1]) & (z >= TABLE_Z) & (z <= OBJ_TOP)
            depth = np.where(face & ~(s > np.nan_to_num(depth, nan=np.inf)), s, depth)
    noisy = depth + np.random.default_rng(seed).normal(0.0, 0.005, depth.shape)
    return noisy.astype(np.float32)


def _object_box() -> np.ndarray:
    """The object's tight pixel box: its face's corners, from the table top up."""
    corners = np.array([[OBJ_X, y, z] for y in OBJ_Y for z in (TABLE_Z, OBJ_TOP)])
    c = MOUNT.base_to_optical(corners)
    uu, vv = INTR.fx * c[:, 0] / c[:, 2] + INTR.cx, INTR.fy * c[:, 1] / c[:, 2] + INTR.cy
    return np.array([[uu.min(), vv.min(), uu.max(), vv.max()]])


OFF = DistanceSettings(support_drop_m=0.0)  # the estimator without the support test


def test_an_object_on_a_table_gets_its_own_distance() -> None:
    depth, box = _scene(), _object_box()
    res = estimate_distances(box, ["furniture"], depth, INTR, MOUNT)
    assert res.method[0] == "depth", res.reason[0]
    assert res.distance_m[0] == pytest.approx(OBJ_X, abs=0.04)
    assert res.point_base[0, 2] == pytest.approx(0.5 * (TABLE_Z + OBJ_TOP), abs=0.3)  # on the table
    # without the test the table top below the box was taken for an occluder: the bug
    old = estimate_distances(box, ["furniture"], depth, INTR, MOUNT, OFF)
    assert old.method[0] == "none" and old.reason[0].startswith(HIDDEN)


def test_an_upright_occluder_in_front_is_still_set_aside() -> None:
    box = _object_box()
    # standing on the floor just before the table, covering the whole object: hidden, as before
    full = _scene(Panel(0.8, -0.3, 0.3, 1.15))
    for s in (None, OFF):
        res = estimate_distances(box, ["furniture"], full, INTR, MOUNT, s)
        assert res.method[0] == "none" and res.reason[0].startswith(HIDDEN)
    # covering the object's lower part only: its layer is set aside, the object above is read
    low = _scene(Panel(0.8, -0.3, 0.3, 0.95))
    res = estimate_distances(box, ["furniture"], low, INTR, MOUNT)
    assert res.method[0] == "depth" and res.distance_m[0] == pytest.approx(OBJ_X, abs=0.05)
    assert res.distance_m[0] == estimate_distances(box, ["furniture"], low, INTR, MOUNT, OFF).distance_m[0]


def test_a_box_holding_only_the_table_top_stays_set_aside() -> None:
    """Nothing stands on the top: the box shows the top itself, which continues below it."""
    depth, box = _scene(with_object=False), _object_box()
    for s in (None, OFF):
        res = estimate_distances(box, ["furniture"], depth, INTR, MOUNT, s)
        assert res.method[0] == "none" and res.reason[0].startswith(HIDDEN)


def _marks(depth: np.ndarray, boxes: np.ndarray, intr: Intrinsics, mount: CameraMount, backend: str) -> np.ndarray:
    s = DistanceSettings()
    rf, rz = range_factor(intr, mount), rise_factor(intr, mount)
    frame = read_frame(boxes, ["furniture"] * len(boxes), depth, intr, mount)
    below, us, vs = below_edge_ranges(frame, rf, rz, s.stages.grid)
    # the box's own grid (the estimator's contact grid over the whole box)
    t = (np.arange(s.grid) + 0.5) / s.grid
    gu = (boxes[:, :1] + (boxes[:, 2:3] - boxes[:, :1]) * t).astype(np.int64).clip(0, intr.width - 1)
    gv = (boxes[:, 1:2] + (boxes[:, 3:4] - boxes[:, 1:2]) * t).astype(np.int64).clip(0, intr.height - 1)
    flat = ((gv * intr.width)[:, :, None] + gu[:, None, :]).reshape(len(boxes), -1)
    obj = (depth.ravel()[flat] * rf.ravel()[flat]).astype(np.float32)
    return support_below(depth, rf, rz, mount.height, us, vs, np.ones(len(boxes), bool), below, obj, flat,
                         s.floor_height_m, s.floor_height_rel, s.layer_tol_m, s.layer_tol_rel,
                         s.support_min_height_m, s.support_drop_m, s.support_rise_m, s.support_gap_px,
                         s.support_max_px, backend=backend)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_support_kernel_compiled_equals_plain_python() -> None:
    rng = np.random.default_rng(4)
    depth = _scene(Panel(0.8, -0.6, -0.2, 1.0))
    x1, y1 = rng.uniform(0, 600, 60), rng.uniform(0, 440, 60)
    boxes = np.column_stack([x1, y1, np.minimum(x1 + rng.uniform(8, 200, 60), 640),
                             np.minimum(y1 + rng.uniform(8, 200, 60), 480)])
    boxes = np.vstack([boxes, _object_box()])
    a = _marks(depth, boxes, INTR, MOUNT, "numba")
    b = _marks(depth, boxes, INTR, MOUNT, "python")
    assert np.array_equal(a, b)
    assert a[-1].sum() >= 8 and 0 < a.any(axis=1).sum() < len(a)  # the object's table top, not all
    with pytest.raises(Exception, match="backend"):
        _marks(depth, boxes, INTR, MOUNT, "cuda")


def test_floor_standing_objects_have_no_support() -> None:
    """The simulator's case: a panel on the floor, floor below its box; and one behind a
    lower panel standing on the floor in front of it (an upright occluder): no marks."""
    mount = CameraMount(height=0.5, pitch=np.deg2rad(10))
    near, far = Panel(1.5, -0.4, 0.4, 0.5), Panel(3.0, -0.5, 0.5, 1.2)
    depth = render_depth(INTR, mount, [near, far])
    boxes = np.vstack([panel_box(INTR, mount, far), panel_box(INTR, mount, near)])
    boxes[0, 3] = panel_box(INTR, mount, near)[1] + 10  # the far box's lower edge crosses the near panel
    assert not _marks(depth, boxes, INTR, mount, "auto").any()


@needs_shared
def test_real_tum_frame_reads_the_dice_and_the_book_on_the_desk() -> None:
    """TUM RGB-D office frame: a yellow dice and a striped book stand on a desk top 0.73 m
    up; their boxes' lower edges meet it. Each is read within 0.15 m of the median horizontal
    range of a patch of its own pixels (back-projected with the mount fitted from the frame);
    the chairs before the desk read as before."""
    z = read_depth_png(TUM / "TUM_depth.png", scale=5000.0)
    intr = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    mount = fit_floor(z, intr).mount
    boxes = np.array([[372, 230, 530, 438], [0, 262, 240, 478], [125, 196, 172, 246], [165, 138, 228, 214]], float)
    res = estimate_distances(boxes, ["furniture"] * 4, z, intr, mount)
    old = estimate_distances(boxes, ["furniture"] * 4, z, intr, mount, OFF)
    own_patch = {2: (205, 238, 135, 165), 3: (150, 200, 180, 222)}  # rows v0:v1, columns u0:u1
    for j, (v0, v1, u0, u1) in own_patch.items():
        vv, uu = np.mgrid[v0:v1, u0:u1]
        ok = np.isfinite(z[vv, uu])
        pb = mount.optical_to_base(backproject(intr, uu[ok].astype(float), vv[ok].astype(float), z[vv, uu][ok]))
        own = float(np.median(np.hypot(pb[:, 0], pb[:, 1])))
        assert 0.78 < float(np.median(pb[:, 2])) < 1.0  # the patch is above the desk top
        assert res.method[j] == "depth", res.reason[j]
        assert res.distance_m[j] == pytest.approx(own, abs=0.15)
        assert old.method[j] == "none" and old.reason[j].startswith(HIDDEN)  # the bug, without the test
    for j in (0, 1):
        assert res.distance_m[j] == old.distance_m[j]


def test_bad_support_settings_are_refused() -> None:
    from inference.distance import DistanceError

    for bad in ({"support_drop_m": -0.1}, {"support_rise_m": -1.0}, {"support_gap_px": -1}, {"support_max_px": 0}):
        with pytest.raises(DistanceError, match="support_"):
            DistanceSettings(**bad)
