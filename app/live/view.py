"""What one Live map update shows, as plain data: `LiveView` and how a pipeline result becomes one.

`live_view` turns a live source (its pose, goal and class colours), the robot's trail and one
`app.pipeline` result into a `LiveView`: hazards nearest first with labels on the nearest few,
the path's zone-coloured segments, the stixels' floor-obstacle points, and the camera picture
with what to draw on it (detection boxes, stixel rows) and where the camera sits in the map
(`camera_pose`). Arrays in map metres; no viser and no drawing here, so it runs and is tested
headless: the Live map page (`app.ui.live_scene`) draws the picture and moves the scene nodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

N_LABELS = 8  # hazards that get a text label (the nearest ones)
FRUSTUM_WIDTH = 320  # the frustum's picture is downscaled: it is a thumbnail in the 3D view
UNKNOWN_CLASS_COLOUR = (200, 200, 200)


@dataclass
class LiveView:
    """Everything one update draws (arrays in map metres)."""

    pose: tuple[float, float, float]
    trail: np.ndarray  # (N, 2)
    segments: np.ndarray  # (S, 2, 3)
    segment_zones: np.ndarray  # (S,) 0 green / 1 yellow / 2 red
    hazard_xy: np.ndarray  # (M, 2)
    hazard_colours: np.ndarray  # (M, 3) uint8
    hazard_labels: list[str]  # for the nearest N_LABELS, in order of hazard_xy
    goal: tuple[float, float] | None = None
    # floor-obstacle points from the stixels (each stripe's nearest obstacle foot), (K, 3)
    obstacle_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    frame_rgb: np.ndarray | None = None  # the camera picture, as the camera took it
    # drawn on the picture by the page: boxes as {"x1", "y1", "x2", "y2", "label"} in pixels,
    # one colour each, and the stixel rows (one per stripe, None where the stripe is clear)
    frame_boxes: list[dict] = field(default_factory=list)
    frame_box_colours: list[tuple[int, int, int]] = field(default_factory=list)
    stixel_rows: list[int | None] | None = None
    camera_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    camera_position: tuple[float, float, float] = (0.0, 0.0, 0.5)
    camera_fov: float = 1.0
    camera_aspect: float = 4 / 3


def live_view(d: Any, trail: Any, res: Any) -> LiveView:
    """What one pipeline result draws: hazards nearest first (labels on the nearest few), the
    path's zone segments, the stixels' obstacle points, and the camera picture with the
    detections and stixel rows to draw on it. `d` is the live source (`pose`, `goal`,
    `colours`), `trail` the robot's past (x, y) positions."""
    hz = res.hazards
    xy = np.array([[h.x, h.y] for h in hz], np.float32).reshape(-1, 2)
    cols = np.array([d.colours.get(h.class_name, UNKNOWN_CLASS_COLOUR) for h in hz],
                    np.uint8).reshape(-1, 3)
    rx, ry, _ = d.pose
    dist = np.hypot(xy[:, 0] - rx, xy[:, 1] - ry) if len(xy) else np.zeros(0)
    order = np.argsort(dist)
    xy, cols, dist = xy[order], cols[order], dist[order]
    names = [hz[i].class_name for i in order]
    labels = [f"{names[i]} {dist[i]:.1f} m" for i in range(min(N_LABELS, len(names)))]
    v = LiveView(pose=d.pose, trail=np.array(trail, np.float32).reshape(-1, 2),
                 segments=res.segments, segment_zones=res.segment_zones, hazard_xy=xy,
                 hazard_colours=cols, hazard_labels=labels, goal=d.goal,
                 obstacle_xyz=np.asarray(res.obstacle_points, np.float32).reshape(-1, 3))
    f = res.frame
    if f.rgb is not None:
        v.frame_rgb = f.rgb
        v.frame_boxes = [{"x1": b["box"][0], "y1": b["box"][1], "x2": b["box"][2],
                          "y2": b["box"][3], "label": b["class_name"]} for b in res.detections]
        v.frame_box_colours = [d.colours.get(b["class_name"], (255, 255, 255))
                               for b in res.detections]
        v.stixel_rows = res.stixel_rows
        if f.mount is not None and f.intrinsics is not None:
            v.camera_wxyz, v.camera_position = camera_pose(f.pose, f.mount)
            v.camera_fov = float(2 * np.arctan(f.intrinsics.height / (2 * f.intrinsics.fy)))
            v.camera_aspect = f.intrinsics.width / f.intrinsics.height
    return v


def camera_pose(pose: tuple[float, float, float], mount: Any
                ) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """(wxyz, position) of the optical frame in the map: what the frustum node needs.
    `pose` is the robot's (x, y, yaw) in the map, `mount` an `inference.camera.CameraMount`."""
    x, y, yaw = pose
    c, s_ = np.cos(yaw), np.sin(yaw)
    r_map_base = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    rot = r_map_base @ mount.rotation_base_optical()
    pos = r_map_base @ mount.translation() + np.array([x, y, 0.0])
    return rotation_wxyz(rot), (float(pos[0]), float(pos[1]), float(pos[2]))


def rotation_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """A 3x3 rotation matrix as a unit quaternion (w, x, y, z), w >= 0 (Shepperd's method:
    divide by the largest of the four squared components, so it stays exact near 180°)."""
    m = np.asarray(r, np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    qa = np.asarray(q) / np.linalg.norm(q)
    if qa[0] < 0:
        qa = -qa
    return (float(qa[0]), float(qa[1]), float(qa[2]), float(qa[3]))


def class_colours() -> dict[str, tuple[int, int, int]]:
    """Class name -> (r, g, b) from the default label set's '#rrggbb' colours (empty if the
    label set cannot be read)."""
    try:
        from labeling.schema import DEFAULT_CLASSES

        return {name: _hex_rgb(col) for name, col, _ in DEFAULT_CLASSES}
    except Exception:  # noqa: BLE001
        return {}


def _hex_rgb(colour: str) -> tuple[int, int, int]:
    return (int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16))
