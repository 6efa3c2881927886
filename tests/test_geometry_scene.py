"""Analytic depth scenes for geometry tests: a floor plane and upright rectangles (walls, boxes,
glass panes) facing the robot, ray-cast exactly per pixel. Depth is then known in closed form,
so distance and stixel-point tests can check against true metres instead of a recorded number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.camera import CameraMount, Intrinsics, floor_points, pixel_rays

# the camera of the distance tests' scenes: a D435i 0.5 m up, pitched 10 degrees down
INTR = Intrinsics.d435i()
MOUNT = CameraMount(height=0.5, pitch=np.deg2rad(10), forward=0.15)


@dataclass(frozen=True)
class Panel:
    """Upright rectangle facing the robot at base x = `x`, spanning y in [y0, y1], z in [0, top].

    `glass` panels return no depth (the sensor sees through them)."""

    x: float
    y0: float
    y1: float
    top: float
    glass: bool = False


def render_depth(intr: Intrinsics, mount: CameraMount, panels: list[Panel], floor: bool = True) -> np.ndarray:
    """Float metres (H, W), NaN where the ray hits nothing (sky / glass with nothing behind)."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(float)
    rays = pixel_rays(intr, u, v)  # pixel (u, v) ray, the same convention as backproject
    rb = rays @ mount.rotation_base_optical().T
    cam = mount.translation()
    best = np.full(u.shape, np.inf)
    if floor:
        fz = floor_points(intr, mount, u, v)[..., 2]
        best = np.where(np.isfinite(fz), fz, best)
    for p in panels:
        if p.glass:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (p.x - cam[0]) / rb[..., 0]
            y = cam[1] + s * rb[..., 1]
            z = cam[2] + s * rb[..., 2]
        hit = (s > 0) & (y >= p.y0) & (y <= p.y1) & (z >= 0) & (z <= p.top)
        best = np.where(hit & (s < best), s, best)
    return np.where(np.isfinite(best), best, np.nan).astype(np.float32)


def panel_box(intr: Intrinsics, mount: CameraMount, p: Panel) -> np.ndarray:
    """Tight xyxy pixel box of a panel's four corners."""
    corners = np.array([[p.x, p.y0, 0], [p.x, p.y1, 0], [p.x, p.y0, p.top], [p.x, p.y1, p.top]])
    c = mount.base_to_optical(corners)
    u = intr.fx * c[:, 0] / c[:, 2] + intr.cx
    v = intr.fy * c[:, 1] / c[:, 2] + intr.cy
    return np.array([u.min(), v.min(), u.max(), v.max()])


def test_rendered_floor_and_panel_depths_are_exact() -> None:
    intr, mount = Intrinsics.d435i(), CameraMount(height=0.5, pitch=0.25, forward=0.1)
    wall = Panel(x=2.1, y0=-0.5, y1=0.5, top=2.0)
    d = render_depth(intr, mount, [wall])
    u, v = 320, int(panel_box(intr, mount, wall)[3] - 5)
    from inference.camera import backproject

    p = mount.optical_to_base(backproject(intr, u, v, d[v, u]))
    assert abs(p[0] - 2.1) < 1e-6  # on the wall plane
    vb = 470
    pf = mount.optical_to_base(backproject(intr, 20, vb, d[vb, 20]))
    assert abs(pf[2]) < 1e-6  # bottom-left corner pixel is floor
