"""Live map page: the robot driving through its map, with hazards, zones and its camera.

What it shows: the occupancy map as a textured ground plane (sent once); the robot (footprint
disc + heading) and its trail; the planned path as ONE line-segments node coloured green /
yellow / red by zone; hazards as ONE point cloud coloured by class, with labels (class and
distance) on the nearest few; the floor-obstacle points of the stixels (each stripe's nearest
obstacle foot, from the active StixelNet or the simulator's truth) as small orange squares;
the camera frustum with the current frame, its detections and its stixel rows;
zone status and fps. Controls: play, pause, speed, click the map to set the goal (replans),
send the current frame to the dataset for annotation.

Updates are incremental: every frame assigns new arrays to the props of existing nodes (one
small message each) instead of removing and re-adding nodes. `LiveScene.update` is what
`hazardnav bench livemap` times against `LiveScene.rebuild`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from app.ui import scene as sn
from app.ui.notify import guarded, notify
from app.ui.render import (
    draw_stixels,
    hex_to_rgb,
    occupancy_image,
    render_overlay,
    zone_colours,
)
from app.ui.state import AppState, ClientState

log = logging.getLogger("hazardnav.ui")

N_LABELS = 8
TRAIL_MAX = 2000
FRUSTUM_WIDTH = 320  # the frustum's picture is downscaled: it is a thumbnail in the 3D view
OBSTACLE_COLOUR = (255, 140, 0)  # stixel floor-obstacle points (orange: red is the path's zone)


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
    frame_rgb: np.ndarray | None = None  # the camera picture (with detections and stixels drawn)
    camera_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    camera_position: tuple[float, float, float] = (0.0, 0.0, 0.5)
    camera_fov: float = 1.0
    camera_aspect: float = 4 / 3


class LiveScene:
    """The Live map's scene nodes and how they change (shared scene: every browser sees it)."""

    def __init__(self, scene: Any) -> None:
        self.scene = scene
        self.map_handle: Any = None
        self.grid: Any = None
        self._built = False
        self.h: dict[str, Any] = {}
        self.on_map_click: Any = None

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

    def _build(self, v: LiveView) -> None:
        s = self.scene
        h = self.h
        h["robot"] = s.add_frame(sn.LIVE_ROBOT, show_axes=False, position=(*v.pose[:2], 0.0))
        disc = _disc_mesh(0.3, 24)
        h["body"] = s.add_mesh_simple(sn.LIVE_ROBOT + "/body", disc[0], disc[1], color=(40, 90, 200),
                                      position=(0, 0, 0.05), cast_shadow=False)
        h["heading"] = s.add_line_segments(sn.LIVE_HEADING, np.array([[[0, 0, 0.08], [0.55, 0, 0.08]]],
                                                                    np.float32),
                                           (255, 255, 255), thickness=4.0, thickness_units="screen")
        h["trail"] = s.add_line_segments(sn.LIVE_TRAIL, _pad_segments(None), (80, 80, 255),
                                         thickness=2.0, thickness_units="screen")
        h["path"] = s.add_line_segments(sn.LIVE_PATH, _pad_segments(None), (0, 0, 0), thickness=0.12,
                                        thickness_units="world")
        h["hazards"] = s.add_point_cloud(sn.LIVE_HAZARDS, np.zeros((1, 3), np.float32),
                                         np.zeros((1, 3), np.uint8), point_size=0.35,
                                         point_shape="circle")
        h["obstacles"] = s.add_point_cloud(sn.LIVE_STIXELS, np.zeros((1, 3), np.float32),
                                           np.array([OBSTACLE_COLOUR], np.uint8), point_size=0.08,
                                           point_shape="square", visible=False)
        h["labels"] = [s.add_label(f"{sn.LIVE_HAZARDS}/label_{i}", "", position=(0, 0, 0.6),
                                   visible=False) for i in range(N_LABELS)]
        h["goal"] = s.add_icosphere(sn.LIVE_GOAL, radius=0.18, color=(255, 0, 200),
                                    position=(0, 0, 0.2), visible=False)
        h["frustum"] = s.add_camera_frustum(sn.LIVE_FRUSTUM, fov=v.camera_fov, aspect=v.camera_aspect,
                                            scale=0.6, color=(30, 30, 30), visible=False,
                                            format="jpeg", jpeg_quality=70)
        self._built = True

    def update(self, v: LiveView) -> None:
        """Move / recolour the existing nodes (built on the first call)."""
        if not self._built:
            self._build(v)
        h = self.h
        x, y, yaw = v.pose
        h["robot"].position = (x, y, 0.0)
        h["robot"].wxyz = tuple(vtf.SO3.from_z_radians(yaw).wxyz)
        tr = np.asarray(v.trail, np.float32)
        if len(tr) >= 2:
            t3 = np.concatenate([tr, np.full((len(tr), 1), 0.02, np.float32)], axis=1)
            h["trail"].points = np.stack([t3[:-1], t3[1:]], axis=1)
        seg = np.asarray(v.segments, np.float32)
        if len(seg):
            col = zone_colours(np.asarray(v.segment_zones, np.int64))
            h["path"].points = seg
            h["path"].colors = np.stack([col, col], axis=1)
            h["path"].visible = True
        else:
            h["path"].visible = False
        hz = np.asarray(v.hazard_xy, np.float32).reshape(-1, 2)
        if len(hz):
            h["hazards"].points = np.concatenate([hz, np.full((len(hz), 1), 0.3, np.float32)], 1)
            h["hazards"].colors = np.asarray(v.hazard_colours, np.uint8).reshape(-1, 3)
            h["hazards"].visible = True
        else:
            h["hazards"].visible = False
        ob = np.asarray(v.obstacle_xyz, np.float32).reshape(-1, 3)
        if len(ob):
            h["obstacles"].points = ob
            h["obstacles"].colors = np.tile(np.array(OBSTACLE_COLOUR, np.uint8), (len(ob), 1))
            h["obstacles"].visible = True
        elif h["obstacles"].visible:
            h["obstacles"].visible = False
        for i, lab in enumerate(h["labels"]):
            if i < len(v.hazard_labels) and i < len(hz):
                lab.text = v.hazard_labels[i]
                lab.position = (float(hz[i, 0]), float(hz[i, 1]), 0.75)
                lab.visible = True
            elif lab.visible:
                lab.visible = False
        if v.goal is not None:
            h["goal"].position = (v.goal[0], v.goal[1], 0.2)
            h["goal"].visible = True
        if v.frame_rgb is not None:
            f = h["frustum"]
            f.image = v.frame_rgb
            f.wxyz = v.camera_wxyz
            f.position = v.camera_position
            f.visible = True

    def rebuild(self, v: LiveView) -> None:
        """The naive way (the benchmark's baseline): remove every node and add it again,
        map texture included, on each update."""
        if self.grid is not None:
            self.scene.remove_by_name(sn.LIVE) if hasattr(self.scene, "remove_by_name") else None
            self.set_map(self.grid)
        self._built = False
        self.update(v)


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


# ---- the simulated robot --------------------------------------------------------------------
class SimDrive:
    """The demo's robot: a maps.sim world, driven frame by frame by the pipeline's planner."""

    def __init__(self, seed: int = 0, fps: float = 10.0, detect_stage: Any = None,
                 camera: bool = True, stixel_stage: Any = None) -> None:
        from app.pipeline import (
            Distances,
            FramePipeline,
            Hazards,
            Plan,
            Stixels,
            Track,
            TruthDetections,
            Zones,
        )
        from maps.navigate import Navigator, NavOptions
        from maps.sim.world import build_world

        self.world = build_world(seed)
        self.sim = None
        if camera:
            from maps.sim.sim import Simulator

            self.sim = Simulator(self.world)
        self.k = 0
        self.grid = self.world.grid
        self.fps = fps
        self.dt = 1.0 / fps
        self.rng = np.random.default_rng(seed)
        free = self.world.free_mask(0.35)
        self._free_cells = np.argwhere(free)
        sx, sy = self._random_free()
        self.pose = (sx, sy, 0.0)
        self.goal = self._far_goal()
        self.t = 0.0
        self._no_path = 0
        self.nav = Navigator(self.grid, self.goal, NavOptions(dt=self.dt))
        self.static_hazards = [self._hazard_dict(o) for o in self.world.hazards]
        self.colours = _class_colours(self.world)
        self.pipeline = FramePipeline([
            ("detect", detect_stage or TruthDetections()),
            ("distance", Distances()),
            ("stixels", stixel_stage or Stixels()),
            ("track", Track()),
            ("hazards", Hazards()),
            ("plan", Plan(self.nav, lambda: self.goal)),
            ("zones", Zones()),
        ])

    def _random_free(self) -> tuple[float, float]:
        """A free cell well clear of every hazard's keep-out disc (so A* can end there)."""
        hz = [(float(o.pose[0]), float(o.pose[1]), 0.5 * max(o.extents[0], o.extents[1]))
              for o in self.world.hazards]
        for _ in range(200):
            r, c = self._free_cells[self.rng.integers(len(self._free_cells))]
            x, y = self.grid.cell_to_world(np.array([r]), np.array([c]))
            x, y = float(x[0]), float(y[0])
            if all(np.hypot(x - hx, y - hy) > hr + 1.2 for hx, hy, hr in hz):
                return x, y
        return x, y

    def _far_goal(self) -> tuple[float, float]:
        best, best_d = None, -1.0
        for _ in range(20):
            g = self._random_free()
            d = np.hypot(g[0] - self.pose[0], g[1] - self.pose[1])
            if d > best_d:
                best, best_d = g, d
        return best  # type: ignore[return-value]

    @staticmethod
    def _hazard_dict(o: Any) -> dict:
        ln, wd = o.extents[0], o.extents[1]
        return {"class_name": o.cls, "x": float(o.pose[0]), "y": float(o.pose[1]),
                "radius": float(0.5 * min(ln, wd)), "box": None, "id": o.id}

    def set_goal(self, x: float, y: float) -> None:
        self.goal = (float(x), float(y))

    def frame(self):
        """Sense: the simulator renders the camera at the robot's pose (when it has one)."""
        from app.pipeline import Frame

        people_objs = self.world.people(self.t)
        people = [{"class_name": "person", "x": float(p.pose[0]), "y": float(p.pose[1]),
                   "radius": 0.25, "box": None, "id": p.id} for p in people_objs]
        truth = [dict(h) for h in self.static_hazards] + people
        if self.sim is None:
            return Frame(t=self.t, pose=self.pose, truth=truth)
        from inference.camera import Pose2D

        sf = self.sim.frame(Pose2D(*self.pose), extra=people_objs, time=self.t,
                            people=[w.state(self.t) for w in self.world.walkers],
                            frame_key=self.k)
        self.k += 1
        by_id = {t["id"]: t for t in truth if "id" in t}
        for lab in sf.objects:
            t = by_id.get(lab.id)
            if t is not None:
                t["box"] = [float(v) for v in lab.box]
        return Frame(t=self.t, pose=self.pose, rgb=sf.rgb, depth=sf.depth,
                     intrinsics=sf.intrinsics, mount=sf.mount, truth=truth, stixels=sf.stixels)

    def step(self):
        """One frame: sense, run the pipeline, move the robot by its command."""
        from maps.dwa import RobotState, step

        res = self.pipeline(self.frame())
        if self.t == 0.0 and len(res.path) >= 2:  # start facing along the first plan
            d = res.path[min(8, len(res.path) - 1)] - res.path[0]
            self.pose = (self.pose[0], self.pose[1], float(np.arctan2(d[1], d[0])))
            res = self.pipeline(self.frame())
        v, w = res.command
        s = step(RobotState(*self.pose), v, w, self.dt)
        self.pose = (s.x, s.y, s.yaw)
        self.t += self.dt
        self._no_path = 0 if self.nav.path is not None else self._no_path + 1
        arrived = np.hypot(self.pose[0] - self.goal[0], self.pose[1] - self.goal[1]) < 0.3
        if arrived or self._no_path > 5:
            self.goal = self._far_goal()  # arrived (or unreachable): keep the demo going
            self._no_path = 0
        return res


class _CameraSource:
    """What a bag replay and a live robot share: a ground grid (a map_server YAML, else the
    source's own map, else an empty floor), the pipeline without simulator ground truth
    (detections need an active model), and BagFrame -> pipeline Frame."""

    def _setup(self, map_yaml: str | None, own_grid: Any, fps: float, detect_stage: Any,
               mount: Any = None, stixel_stage: Any = None, intrinsics: str | None = None) -> None:
        from app.pipeline import (
            Distances,
            FramePipeline,
            Hazards,
            Stixels,
            Track,
            TruthDetections,
            Zones,
        )
        from inference.camera import CameraMount
        from maps.grid import OccupancyGrid

        # the user's mount, else the bag's /tf_static one (per frame), else the default
        self.mount_override = mount
        self.default_mount = CameraMount()
        self.intrinsics_file = intrinsics  # the user's intrinsics (--intrinsics), per frame size
        self._intrinsics: dict[tuple[int, int], Any] = {}

        self.fps = fps
        self.dt = 1.0 / fps
        if map_yaml:
            from maps.mapserver import load_map

            self.grid = load_map(map_yaml)
        else:
            self.grid = own_grid or OccupancyGrid(data=np.zeros((400, 400), np.int8),
                                                  resolution=0.05, origin=(-10.0, -10.0, 0.0))
        self.pose = (0.0, 0.0, 0.0)
        self.goal = None
        self.t = 0.0
        self.frames_read = 0
        self.dropped = 0
        self.speed = 1.0  # set by LiveMap from its speed slider
        self.colours = _class_colours(None)
        self.pipeline = FramePipeline([
            ("detect", detect_stage or TruthDetections()),
            ("distance", Distances()),
            ("stixels", stixel_stage or Stixels()),
            ("track", Track()),
            ("hazards", Hazards(include_truth=False)),
            ("zones", Zones()),
        ])

    def set_goal(self, x: float, y: float) -> None:
        self.goal = (float(x), float(y))  # shown; the source drives itself

    def _to_frame(self, bf: Any):
        from app.pipeline import Frame

        self.frames_read += 1
        if bf.pose is not None:
            self.pose = tuple(float(v) for v in bf.pose)
        self.t = bf.time
        mount = self.mount_override or bf.mount
        intr = bf.intrinsics
        if self.intrinsics_file:
            from inference.intrinsics_io import load_intrinsics

            size = (bf.rgb.shape[1], bf.rgb.shape[0])
            if size not in self._intrinsics:
                self._intrinsics[size] = load_intrinsics(self.intrinsics_file, *size)
            intr = self._intrinsics[size]
        return Frame(t=bf.time, pose=self.pose, rgb=bf.rgb, depth=bf.depth_mm,
                     intrinsics=intr, mount=mount or self.default_mount,
                     mount_known=mount is not None)


class BagReplay(_CameraSource):
    """A recorded ROS bag replayed as the live source (looping) through the same pipeline.
    Without --map the ground plane is the bag's own OccupancyGrid, else an empty floor."""

    def __init__(self, bag: str, map_yaml: str | None = None, fps: float = 10.0,
                 detect_stage: Any = None, mount: Any = None, stixel_stage: Any = None,
                 intrinsics: str | None = None) -> None:
        from app.ros.frames import read_map

        self.bag = bag
        self._setup(map_yaml, None if map_yaml else read_map(bag), fps, detect_stage, mount, stixel_stage,
                    intrinsics)
        self._clock: float | None = None  # playback time in the bag's clock
        self._wall: float | None = None
        self._it = None

    def _next(self):
        from app.ros.frames import FrameOptions, iter_frames

        for _ in range(2):
            if self._it is None:  # a broken frame is skipped (logged), not the end of the replay
                self._it = iter_frames(self.bag, options=FrameOptions(skip_bad=True), on_warning=log.warning)
            try:
                return next(self._it)
            except StopIteration:
                self._it = None  # loop the recording
        raise RuntimeError(f"{self.bag}: no frames to replay")

    def frame(self):
        """The recorded frame due now. The playback clock runs at `speed` x wall time while
        playing; frames whose time has already passed (the pipeline fell behind) are
        dropped, never queued, and counted in `dropped`."""
        now = time.monotonic()
        elapsed = 0.0 if self._wall is None else min(now - self._wall, 1.0) * self.speed
        self._wall = now
        bf = self._next()
        if self._clock is None or bf.time <= self.t:  # first frame, or the loop restarted
            self._clock = bf.time
        else:
            self._clock += elapsed
            while bf.time < self._clock - 1e-6:
                nxt = self._next()
                if nxt.time <= bf.time:  # wrapped around (or a 1-frame bag): start over
                    bf, self._clock = nxt, nxt.time
                    break
                self.dropped += 1
                bf = nxt
        if self.frames_read and bf.time > self.t:
            gap = bf.time - self.t
            self.dt = float(np.clip(0.8 * self.dt + 0.2 * gap, 0.005, 1.0))
        return self._to_frame(bf)

    def step(self):
        return self.pipeline(self.frame())


class LiveRobot(_CameraSource):
    """A robot streaming over rosbridge as the live source. Only the newest frame is kept
    (a slow pipeline drops frames instead of queueing them); each result's zone and hazards
    are published back to the robot. The map and tracks persist across reconnects."""

    def __init__(self, url: str, map_yaml: str | None = None, fps: float = 10.0,
                 detect_stage: Any = None, topics: Any = None, mount: Any = None,
                 stixel_stage: Any = None, intrinsics: str | None = None) -> None:
        from app.ros.live import RosbridgeSource

        self.url = url
        self._setup(map_yaml, None, fps, detect_stage, mount, stixel_stage, intrinsics)
        self._latest = None
        self._cond = threading.Condition()
        self.source = RosbridgeSource(url, self._on_frame, topics)
        self.source.start()

    def _on_frame(self, bf) -> None:
        with self._cond:
            if self._latest is not None:
                self.dropped += 1
            self._latest = bf
            self._cond.notify_all()

    def frame(self, timeout: float = 5.0):
        with self._cond:
            if self._latest is None:
                self._cond.wait(timeout)
            bf, self._latest = self._latest, None
        if bf is None:
            raise RuntimeError(f"no camera frame from {self.url} in {timeout:.0f} s "
                               f"(connected: {self.source.connected})")
        return self._to_frame(bf)

    def step(self):
        res = self.pipeline(self.frame())
        self.source.publish_zone(res.zone, {"hazards": len(res.hazards), "t": res.frame.t})
        self.source.publish_hazards([{"x": h.x, "y": h.y, "label": h.class_name, "zone": None}
                                     for h in res.hazards])
        return res

    def close(self) -> None:
        self.source.stop()


def live_view(d: Any, trail: Any, res: Any) -> LiveView:
    """What one pipeline result draws: hazards nearest first (labels on the nearest few), the
    path's zone segments, the stixels' obstacle points, and the camera picture with the
    detections and stixel rows on it."""
    hz = res.hazards
    xy = np.array([[h.x, h.y] for h in hz], np.float32).reshape(-1, 2)
    cols = np.array([d.colours.get(h.class_name, (200, 200, 200)) for h in hz],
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
        boxes = [{"x1": b["box"][0], "y1": b["box"][1], "x2": b["box"][2], "y2": b["box"][3],
                  "label": b["class_name"]} for b in res.detections]
        img = render_overlay(f.rgb, boxes, [d.colours.get(b["class_name"], (255, 255, 255))
                                            for b in res.detections])
        img = draw_stixels(img, res.stixel_rows)
        step = max(1, img.shape[1] // FRUSTUM_WIDTH)
        v.frame_rgb = np.ascontiguousarray(img[::step, ::step])
        if f.mount is not None and f.intrinsics is not None:
            v.camera_wxyz, v.camera_position = camera_pose(f.pose, f.mount)
            v.camera_fov = float(2 * np.arctan(f.intrinsics.height / (2 * f.intrinsics.fy)))
            v.camera_aspect = f.intrinsics.width / f.intrinsics.height
    return v


def camera_pose(pose: tuple[float, float, float], mount: Any):
    """(wxyz, position) of the optical frame in the map: what the frustum node needs."""
    x, y, yaw = pose
    c, s_ = np.cos(yaw), np.sin(yaw)
    r_map_base = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    rot = r_map_base @ mount.rotation_base_optical()
    pos = r_map_base @ mount.translation() + np.array([x, y, 0.0])
    return tuple(vtf.SO3.from_matrix(rot).wxyz), tuple(float(p) for p in pos)


def _class_colours(world: Any) -> dict[str, tuple[int, int, int]]:
    try:
        from labeling.schema import DEFAULT_CLASSES

        return {name: hex_to_rgb(col) for name, col, _ in DEFAULT_CLASSES}
    except Exception:  # noqa: BLE001
        return {}


# ---- the shared live run --------------------------------------------------------------------
class LiveMap:
    """Runs the simulated robot in a thread and draws each frame into the shared scene."""

    def __init__(self, server: viser.ViserServer, app: AppState, fps: float = 10.0,
                 seed: int = 0, bag: str | None = None, map_yaml: str | None = None,
                 rosbridge: str | None = None, mount: Any = None, intrinsics: str | None = None) -> None:
        self.server, self.app = server, app
        self.bag, self.map_yaml, self.rosbridge = bag, map_yaml, rosbridge
        self.mount = mount  # the real camera's CameraMount for a bag or robot (None: the default)
        self.intrinsics = intrinsics  # an intrinsics file replacing the source's CameraInfo
        self.fps = fps
        self.seed = seed
        self.scene = LiveScene(server.scene)
        self.scene.on_map_click = self._on_map_click
        self.drive: SimDrive | None = None
        self.playing = threading.Event()
        self.playing.set()
        self.speed = 1.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.trail: deque = deque(maxlen=TRAIL_MAX)
        self.last: Any = None
        self.status = "Live map: starting the simulated robot..."
        self.updates = 0
        self.update_fps = 0.0
        self.error = ""

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="live-map", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        close = getattr(self.drive, "close", None)
        if close is not None:
            close()

    def _run(self) -> None:
        try:
            from app.pipeline import (
                ModelDetections,
                Stixels,
                store_detector_loader,
                store_stixel_loader,
            )

            store = self.app.store
            detect = ModelDetections(active=lambda: store.models.active("detector"),
                                     load=store_detector_loader(store))
            stixels = Stixels(active=lambda: store.models.active("stixels"), load=store_stixel_loader(store))
            if self.rosbridge:
                self.drive = LiveRobot(self.rosbridge, self.map_yaml, fps=self.fps,
                                       detect_stage=detect, mount=self.mount, stixel_stage=stixels,
                                       intrinsics=self.intrinsics)
            elif self.bag:
                self.drive = BagReplay(self.bag, self.map_yaml, fps=self.fps, detect_stage=detect,
                                       mount=self.mount, stixel_stage=stixels, intrinsics=self.intrinsics)
            else:
                self.drive = SimDrive(seed=self.seed, fps=self.fps, detect_stage=detect,
                                      stixel_stage=stixels)
            self.scene.set_map(self.drive.grid)
        except Exception as e:  # noqa: BLE001 - show why instead of a blank map
            log.exception("live map could not start")
            self.error = f"{type(e).__name__}: {e}"
            self.status = f"Live map unavailable: {self.error}"
            return
        t_last = time.monotonic()
        n_window, t_window = 0, time.monotonic()
        while not self._stop.is_set():
            if not self.playing.is_set():
                self._stop.wait(0.1)
                t_last = time.monotonic()
                continue
            if hasattr(self.drive, "speed"):
                self.drive.speed = self.speed
            try:
                res = self.drive.step()
            except Exception as e:  # noqa: BLE001 - a lost robot or bad frame: say so, retry
                log.warning("live source: %s", e)
                self.status = f"Live map source error: {e}"
                self._stop.wait(1.0)
                continue
            self.trail.append(self.drive.pose[:2])
            self.last = res
            with self.server.atomic():
                self.scene.update(self.view(res))
            self.updates += 1
            n_window += 1
            now = time.monotonic()
            if now - t_window >= 1.0:
                self.update_fps = n_window / (now - t_window)
                n_window, t_window = 0, now
            self.status = self.describe(res)
            period = self.drive.dt / max(self.speed, 0.05)
            t_last += period
            delay = t_last - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                t_last = time.monotonic()

    def view(self, res: Any) -> LiveView:
        return live_view(self.drive, self.trail, res)

    def describe(self, res: Any) -> str:
        src = res.detection_source
        truth_note = " (no trained model active yet: showing the simulator's ground truth)" \
            if src == "ground truth" else ""
        if self.rosbridge:
            origin = f"source: live robot {self.rosbridge}"
        elif self.bag:
            origin = f"source: ROS bag {self.bag}"
        else:
            origin = "source: simulated robot"
        m = res.frame.mount
        if m is not None and (self.rosbridge or self.bag):
            origin += f" · camera {m.height:.2f} m up, {np.degrees(m.pitch):.1f}° down"
        dropped = getattr(self.drive, "dropped", 0)
        if dropped:
            origin += f" ({dropped} frames dropped to keep up)"
        err = "" if not res.errors else "  \nerrors: " + "; ".join(
            f"{k}: {v}" for k, v in res.errors.items())
        return (f"**Zone: {res.zone.upper()}** · {self.update_fps:.1f} updates/s · "
                f"{len(res.hazards)} hazards  \n{origin}  \ndetections: {src}{truth_note}"
                + (f" · stixels: {res.stixel_source}, {len(res.obstacle_points)} obstacle points"
                   if res.stixel_source else "")
                + (f"  \nreplanned: {res.replan}" if res.replan else "")
                + (f"  \nflagged: {res.flagged}" if res.flagged else "") + err)

    def _on_map_click(self, event) -> None:
        @guarded(event.client)
        def run() -> None:
            if self.drive is None:
                return
            o, dvec = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
            if abs(dvec[2]) < 1e-9:
                return
            tt = -o[2] / dvec[2]
            p = o + tt * dvec
            self.drive.set_goal(float(p[0]), float(p[1]))
            notify(event.client, "New goal", f"({p[0]:.1f}, {p[1]:.1f}) m: replanning", "green", 3.0)

        run()

    def send_frame_to_dataset(self) -> int | None:
        """The closed loop: the current camera frame becomes an image to annotate."""
        res = self.last
        if res is None or res.frame.rgb is None:
            return None
        f = res.frame
        store = self.app.store
        mount = None if f.mount is None else f.mount.to_dict()
        iid = store.images.add(f.rgb, split="train", source="synthetic", depth=f.depth,
                              intrinsics=f.intrinsics.to_dict() if f.intrinsics else None,
                              pose=f.pose, capture_time=time.time(),
                              meta={"from": "live map", "flag": res.flagged or "operator",
                                    "camera_mount": mount})
        store.images.set_flag(iid, True)
        return iid


# ---- per-browser panel ----------------------------------------------------------------------
@dataclass
class LivePanel:
    client: viser.ClientHandle
    app: AppState
    status: Any = None
    extra: dict = field(default_factory=dict)

    def focus(self) -> None:
        live = self.app.live
        if live is None or live.drive is None:
            return
        x, y, _ = live.drive.pose
        cam = self.client.camera
        cam.up_direction = (0.0, 0.0, 1.0)
        cam.fov = float(np.deg2rad(55))
        cam.position = (x - 6.0, y - 9.0, 12.0)
        cam.look_at = (x, y, 0.0)


def build_panel(client: viser.ClientHandle, app: AppState, cs: ClientState) -> LivePanel:
    gui = client.gui
    panel = LivePanel(client=client, app=app)
    live: LiveMap | None = app.live
    panel.status = gui.add_markdown(live.status if live else "Live map is off.")
    play = gui.add_button_group("Run", ("Play", "Pause"))
    speed = gui.add_slider("Speed", min=0.25, max=4.0, step=0.25, initial_value=1.0)
    show = gui.add_button("Show map", icon=viser.Icon.MAP)
    send = gui.add_button("Send frame to dataset", icon=viser.Icon.PHOTO)
    gui.add_markdown("Click the map to set a new goal.")
    panel.extra.update(play=play, speed=speed, show=show, send=send)

    @play.on_click
    @guarded(client)
    def _(event) -> None:
        if live is None:
            return
        if event.target.value == "Play":
            live.playing.set()
        else:
            live.playing.clear()

    @speed.on_update
    @guarded(client)
    def _(_e) -> None:
        if live is not None:
            live.speed = float(speed.value)

    @show.on_click
    @guarded(client)
    def _(_e) -> None:
        panel.focus()

    @send.on_click
    @guarded(client)
    def _(_e) -> None:
        iid = live.send_frame_to_dataset() if live else None
        if iid is None:
            notify(client, "No camera frame", "This source has no camera picture to send.", "gray")
        else:
            notify(client, "Sent to annotation", f"Image {iid} (flagged) is in the dataset.",
                   "green")

    return panel


def refresh_status(app: AppState) -> None:
    """Copy the live status line into every browser's Live map panel (when it changed)."""
    live: LiveMap | None = app.live
    if live is None:
        return
    text = live.status
    with app.lock:
        panels = [cs.pages.get("livemap") for cs in app.clients.values()]
    for p in panels:
        if p is not None and p.status is not None and p.status.content != text:
            try:
                p.status.content = text
            except Exception:  # noqa: BLE001 - client gone
                continue
