"""Back-projection, projection and frame transforms (REP-103) of inference.camera."""

from __future__ import annotations

import numpy as np
import pytest

from inference.camera import (
    CameraMount,
    Intrinsics,
    Pose2D,
    backproject,
    floor_points,
    map_to_optical,
    optical_to_map,
    project,
)


def test_backproject_vectorised_equals_k_inverse_per_pixel() -> None:
    intr = Intrinsics(600.0, 610.0, 318.2, 241.7, 640, 480)
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 640, 500), rng.uniform(0, 480, 500)
    z = rng.uniform(0.2, 10, 500)
    pts = backproject(intr, u, v, z)
    k_inv = np.linalg.inv(intr.K)
    for i in range(0, 500, 37):
        expect = z[i] * k_inv @ np.array([u[i], v[i], 1.0])
        np.testing.assert_allclose(pts[i], expect, rtol=1e-12, atol=1e-12)
    # image-shaped input keeps its shape
    vv, uu = np.mgrid[0:4, 0:5]
    assert backproject(intr, uu, vv, np.ones((4, 5))).shape == (4, 5, 3)


def test_project_inverts_backproject() -> None:
    intr = Intrinsics.d435i()
    rng = np.random.default_rng(2)
    u, v, z = rng.uniform(0, 640, 100), rng.uniform(0, 480, 100), rng.uniform(0.3, 8, 100)
    pu, pv, pz = project(intr, backproject(intr, u, v, z))
    np.testing.assert_allclose(np.stack([pu, pv, pz]), np.stack([u, v, z]), atol=1e-9)


def test_optical_axis_points_forward_and_down_with_pitch() -> None:
    mount = CameraMount(height=0.6, pitch=np.deg2rad(30), forward=0.2)
    p = mount.optical_to_base(np.array([0.0, 0.0, 1.0]))
    # one metre along the optical axis: forward cos(30), down sin(30), from (0.2, 0, 0.6)
    np.testing.assert_allclose(p, [0.2 + np.cos(np.deg2rad(30)), 0.0, 0.6 - 0.5], atol=1e-12)
    # optical x (right) is base -y
    right = mount.optical_to_base(np.array([1.0, 0.0, 0.0])) - mount.translation()
    np.testing.assert_allclose(right, [0, -1, 0], atol=1e-12)


def test_map_round_trip_and_yaw() -> None:
    mount, pose = CameraMount(0.5, 0.2, 0.1), Pose2D(3.0, -1.0, np.pi / 2)
    pts = np.random.default_rng(3).normal(size=(20, 3))
    np.testing.assert_allclose(map_to_optical(optical_to_map(pts, mount, pose), mount, pose), pts, atol=1e-12)
    # a point 1 m ahead of a robot facing +y (yaw 90 deg) is at map (x, y + 1)
    ahead = Pose2D(3.0, -1.0, np.pi / 2).base_to_map(np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(ahead, [3.0, 0.0, 0.0], atol=1e-12)


def test_floor_points_lie_on_floor_and_horizon_is_nan() -> None:
    intr, mount = Intrinsics.d435i(), CameraMount(height=0.45, pitch=0.3)
    u = np.array([10.0, 320.0, 600.0, 320.0])
    v = np.array([470.0, 400.0, 300.0, 0.0])  # the last pixel looks above the horizon
    p = floor_points(intr, mount, u, v)
    base = mount.optical_to_base(p[:3])
    np.testing.assert_allclose(base[:, 2], 0.0, atol=1e-12)
    pu, pv, _ = project(intr, p[:3])
    np.testing.assert_allclose(np.stack([pu, pv]), np.stack([u[:3], v[:3]]), atol=1e-9)
    assert np.all(np.isnan(p[3]))


def test_a_recorded_mount_reads_the_same_in_every_stored_form():
    """The distance job and the stixel depth channel read one parser: the forms stores have
    held give one mount; only the stixel reader refuses a mount without a height."""
    from inference.camera import recorded_mount

    m = CameraMount(height=0.7, pitch=0.2, forward=0.1)
    for meta in ({"camera_mount": m.to_dict()}, {"mount": m.to_dict()}):
        assert CameraMount.from_dict(recorded_mount(meta)) == m
    legacy = recorded_mount({"camera_height": 0.7, "camera_pitch": 0.2})
    assert CameraMount.from_dict(legacy) == CameraMount(height=0.7, pitch=0.2)
    assert recorded_mount({"other": 1}) is None and recorded_mount(None) is None
    assert CameraMount.from_dict({"pitch": 0.2}) == CameraMount(pitch=0.2)
    with pytest.raises(ValueError, match="height"):
        CameraMount.from_dict({"pitch": 0.2}, need_height=True)
    with pytest.raises(ValueError, match="'tall'"):
        CameraMount.from_dict({"height": "tall"})
