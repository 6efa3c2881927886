"""Stixel (u, v) + depth -> 3D floor-obstacle points that land on the obstacle."""

from __future__ import annotations

import numpy as np

from inference.camera import CameraMount, Intrinsics, Pose2D, project
from inference.stixels.points import stixel_points
from tests.test_geometry_scene import Panel, render_depth

INTR = Intrinsics.d435i()
MOUNT = CameraMount(height=0.45, pitch=np.deg2rad(15), forward=0.1)


def _foot_rows(wall: Panel, us: np.ndarray) -> np.ndarray:
    """Image row where the wall meets the floor at columns us (the stixel ground truth)."""
    # foot line points across the wall, projected; interpolate v at the wanted columns
    ys = np.linspace(wall.y0, wall.y1, 200)
    foot = MOUNT.base_to_optical(np.stack([np.full_like(ys, wall.x), ys, np.zeros_like(ys)], 1))
    u, v, _ = project(INTR, foot)
    order = np.argsort(u)
    return np.interp(us, u[order], v[order])


def test_points_land_on_the_obstacle_foot() -> None:
    wall = Panel(x=1.8, y0=-0.6, y1=0.6, top=1.0)
    depth = render_depth(INTR, MOUNT, [wall])
    us = np.arange(10, 640, 20, dtype=float)
    corners = MOUNT.base_to_optical(np.array([[1.8, 0.6, 0.0], [1.8, -0.6, 0.0]]))
    u_left, u_right = project(INTR, corners)[0]
    on_wall = (us > u_left + 3) & (us < u_right - 3)
    cols = us[on_wall]
    rows = np.floor(_foot_rows(wall, cols))
    on_wall = np.ones(len(cols), bool)
    pts = stixel_points(cols[on_wall], rows[on_wall], depth, INTR, MOUNT, pose=Pose2D(2.0, 1.0, np.pi / 2))
    assert on_wall.sum() > 10 and set(pts.method) == {"depth"}
    np.testing.assert_allclose(pts.base[:, 0], 1.8, atol=0.02)  # on the wall plane
    assert np.all(np.abs(pts.base[:, 2]) < 0.05)  # at its foot
    assert np.all((pts.base[:, 1] > -0.62) & (pts.base[:, 1] < 0.62))
    # map frame: robot at (2, 1) facing +y, so base x -> map +y
    np.testing.assert_allclose(pts.map[:, 1], 1.0 + 1.8, atol=0.02)


def test_no_depth_falls_back_to_floor_plane_and_free_stripes_skipped() -> None:
    wall = Panel(x=1.5, y0=-2, y1=2, top=1.0)
    depth = render_depth(INTR, MOUNT, [wall])
    depth[:] = np.nan  # glass / dropout: no returns
    us = np.array([100.0, 320.0, np.nan])
    v = _foot_rows(wall, us[:2])
    pts = stixel_points(us, np.append(np.floor(v), 300.0), depth, INTR, MOUNT)
    assert len(pts.u) == 2 and list(pts.method) == ["floor_plane", "floor_plane"]
    np.testing.assert_allclose(pts.base[:, 0], 1.5, atol=0.02)
    np.testing.assert_allclose(pts.base[:, 2], 0.0, atol=1e-9)


def test_a_frame_with_every_stripe_free_has_no_points() -> None:
    """A model that sees no obstacle in the whole frame (every row None) used to raise in the
    live pipeline's stixels stage (found by `hazardnav bench live`)."""
    depth = np.full((INTR.height, INTR.width), 2.0)
    us = np.arange(10, 640, 20, dtype=float)
    pts = stixel_points(us, np.full(len(us), np.nan), depth, INTR, MOUNT, pose=Pose2D(0, 0, 0))
    assert pts.map.shape == (0, 3) and len(pts.method) == 0
