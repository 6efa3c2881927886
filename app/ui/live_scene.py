"""The Live map's 3D scene: its nodes, and how one `app.live.view.LiveView` moves them.

What it draws: the occupancy map as a textured ground plane (sent once); the robot (footprint
disc + heading) and its trail; the planned path as ONE line-segments node coloured green /
yellow / red by zone; hazards as ONE point cloud coloured by class, with labels (class and
distance) on the nearest few; the floor-obstacle points of the stixels as small orange
squares; the camera frustum with the current picture, its detections and its stixel rows
drawn on it. The scene is shared: every browser sees the same nodes.

Updates are incremental: every frame assigns new arrays to the props of existing nodes (one
small message each) instead of removing and re-adding nodes. `LiveScene.update` is what
`hazardnav bench livemap` times against `LiveScene.rebuild`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from app.live.view import FRUSTUM_WIDTH, N_LABELS, LiveView
from app.ui import scene as sn
from app.ui.render import draw_stixels, occupancy_image, render_overlay, zone_colours

OBSTACLE_COLOUR = (255, 140, 0)  # stixel floor-obstacle points (orange: red is the path's zone)


@dataclass
class LiveHandles:
    """The Live map's scene nodes, added on the first update."""

    robot: viser.FrameHandle
    body: viser.MeshHandle
    heading: viser.LineSegmentsHandle
    trail: viser.LineSegmentsHandle
    path: viser.LineSegmentsHandle
    hazards: viser.PointCloudHandle
    obstacles: viser.PointCloudHandle
    labels: list[viser.LabelHandle]
    goal: viser.IcosphereHandle
    frustum: viser.CameraFrustumHandle


LIVE_WORLD = "/live/world"  # the simulated world's meshes (a bag or robot has none)


class LiveScene:
    """The Live map's scene nodes and how they change (shared scene: every browser sees it)."""

    def __init__(self, scene: Any) -> None:
        self.scene = scene
        self.map_handle: viser.ImageHandle | None = None
        self.grid: Any = None
        self.h: LiveHandles | None = None
        self.on_map_click: Callable[[Any], None] | None = None
        self.world_handle: viser.GlbHandle | None = None
        self.world_glb = b""  # what was sent, kept for the tests that read it back

    def set_map(self, grid: Any) -> None:
        """Send the occupancy texture once (re-sent only when the map itself changes)."""
        self.grid = grid
        img = occupancy_image(grid.data)
        hgt, wid = grid.data.shape
        res = float(grid.resolution)
        ox, oy = float(grid.origin[0]), float(grid.origin[1])
        self.map_handle = self.scene.add_image(
            sn.LIVE_MAP, img, wid * res, hgt * res, format="png",
            position=(ox + wid * res / 2, oy + hgt * res / 2, 0.0),
            cast_shadow=False, receive_shadow=False,
        )
        if self.on_map_click is not None:
            self.map_handle.on_click(self.on_map_click)

    def set_world(self, world: Any, colours: dict[str, tuple[int, int, int]]) -> None:
        """The simulated world's walls, stairs and furniture around the hazard points.

        Sent once per world as one binary glTF. No floor (the map picture lies at z = 0) and
        walls cut to 1.2 m so the map and robot stay visible from an angle. Meshes carry no
        click handler, so a click on the map still reaches it through them.
        """
        from maps.sim.meshes import world_glb

        self.world_glb = world_glb(world, floor=False, wall_height=1.2, class_colours=colours)
        self.world_handle = self.scene.add_glb(LIVE_WORLD, self.world_glb,
                                               cast_shadow=False, receive_shadow=False)

    def _build(self, v: LiveView) -> LiveHandles:
        s = self.scene
        disc = _disc_mesh(0.3, 24)
        return LiveHandles(
            robot=s.add_frame(sn.LIVE_ROBOT, show_axes=False, position=(*v.pose[:2], 0.0)),
            body=s.add_mesh_simple(sn.LIVE_ROBOT + "/body", disc[0], disc[1], color=(40, 90, 200),
                                   position=(0, 0, 0.05), cast_shadow=False),
            heading=s.add_line_segments(sn.LIVE_HEADING,
                                        np.array([[[0, 0, 0.08], [0.55, 0, 0.08]]], np.float32),
                                        (255, 255, 255), thickness=4.0, thickness_units="screen"),
            trail=s.add_line_segments(sn.LIVE_TRAIL, _pad_segments(None), (80, 80, 255),
                                      thickness=2.0, thickness_units="screen"),
            path=s.add_line_segments(sn.LIVE_PATH, _pad_segments(None), (0, 0, 0), thickness=0.12,
                                     thickness_units="world"),
            hazards=s.add_point_cloud(sn.LIVE_HAZARDS, np.zeros((1, 3), np.float32),
                                      np.zeros((1, 3), np.uint8), point_size=0.35,
                                      point_shape="circle"),
            obstacles=s.add_point_cloud(sn.LIVE_STIXELS, np.zeros((1, 3), np.float32),
                                        np.array([OBSTACLE_COLOUR], np.uint8), point_size=0.08,
                                        point_shape="square", visible=False),
            labels=[s.add_label(f"{sn.LIVE_HAZARDS}/label_{i}", "", position=(0, 0, 0.6),
                                visible=False) for i in range(N_LABELS)],
            goal=s.add_icosphere(sn.LIVE_GOAL, radius=0.18, color=(255, 0, 200),
                                 position=(0, 0, 0.2), visible=False),
            frustum=s.add_camera_frustum(sn.LIVE_FRUSTUM, fov=v.camera_fov, aspect=v.camera_aspect,
                                         scale=0.6, color=(30, 30, 30), visible=False,
                                         format="jpeg", jpeg_quality=70),
        )

    def update(self, v: LiveView) -> None:
        """Move / recolour the existing nodes (built on the first call)."""
        if self.h is None:
            self.h = self._build(v)
        h = self.h
        x, y, yaw = v.pose
        h.robot.position = (x, y, 0.0)
        h.robot.wxyz = tuple(vtf.SO3.from_z_radians(yaw).wxyz)
        tr = np.asarray(v.trail, np.float32)
        if len(tr) >= 2:
            t3 = np.concatenate([tr, np.full((len(tr), 1), 0.02, np.float32)], axis=1)
            h.trail.points = np.stack([t3[:-1], t3[1:]], axis=1)
        seg = np.asarray(v.segments, np.float32)
        if len(seg):
            col = zone_colours(np.asarray(v.segment_zones, np.int64))
            h.path.points = seg
            h.path.colors = np.stack([col, col], axis=1)
            h.path.visible = True
        else:
            h.path.visible = False
        hz = np.asarray(v.hazard_xy, np.float32).reshape(-1, 2)
        if len(hz):
            h.hazards.points = np.concatenate([hz, np.full((len(hz), 1), 0.3, np.float32)], 1)
            h.hazards.colors = np.asarray(v.hazard_colours, np.uint8).reshape(-1, 3)
            h.hazards.visible = True
        else:
            h.hazards.visible = False
        ob = np.asarray(v.obstacle_xyz, np.float32).reshape(-1, 3)
        if len(ob):
            h.obstacles.points = ob
            h.obstacles.colors = np.tile(np.array(OBSTACLE_COLOUR, np.uint8), (len(ob), 1))
            h.obstacles.visible = True
        elif h.obstacles.visible:
            h.obstacles.visible = False
        for i, lab in enumerate(h.labels):
            if i < len(v.hazard_labels) and i < len(hz):
                lab.text = v.hazard_labels[i]
                lab.position = (float(hz[i, 0]), float(hz[i, 1]), 0.75)
                lab.visible = True
            elif lab.visible:
                lab.visible = False
        if v.goal is not None:
            h.goal.position = (v.goal[0], v.goal[1], 0.2)
            h.goal.visible = True
        if v.frame_rgb is not None:
            f = h.frustum
            f.image = frustum_picture(v)
            f.wxyz = v.camera_wxyz
            f.position = v.camera_position
            f.visible = True

    def rebuild(self, v: LiveView) -> None:
        """The naive way (the benchmark's baseline): remove every node and add it again,
        map texture included, on each update."""
        if self.grid is not None:
            self.scene.remove_by_name(sn.LIVE) if hasattr(self.scene, "remove_by_name") else None
            self.set_map(self.grid)
        self.h = None
        self.update(v)


def frustum_picture(v: LiveView) -> np.ndarray:
    """The camera picture with its detection boxes and stixel rows drawn at full size, then
    downscaled to a thumbnail about FRUSTUM_WIDTH wide."""
    img = render_overlay(v.frame_rgb, v.frame_boxes, v.frame_box_colours)
    img = draw_stixels(img, v.stixel_rows)
    step = max(1, img.shape[1] // FRUSTUM_WIDTH)
    return np.ascontiguousarray(img[::step, ::step])


def _disc_mesh(radius: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    verts = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([radius * np.cos(a), radius * np.sin(a),
                                                         np.zeros(n)], 1)]).astype(np.float32)
    faces = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)], np.uint32)
    return verts, faces


def _pad_segments(seg: np.ndarray | None) -> np.ndarray:
    if seg is None or len(seg) == 0:
        return np.zeros((1, 2, 3), np.float32)
    return np.asarray(seg, np.float32)
