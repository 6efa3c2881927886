"""Turn a bag's streams into camera frames: colour + aligned depth + intrinsics + pose + time.

Topic mapping is auto-detected and can be overridden (`TopicMap`). Pairing rules:
- depth: the depth message nearest in time to the colour frame, within `depth_tolerance_s`
  (default 0.05 s, a third of a frame at 6 Hz, several frames at 30 Hz); none -> no depth;
- CameraInfo: often sparse or latched, so the latest one at or before the frame, else the
  nearest one after it;
- pose: the nearest odometry message within `pose_tolerance_s` (default 0.1 s), else the
  tf chain (map|odom -> base) at the frame time; none -> no pose.
Times are header stamps, falling back to the bag's receive time when a stamp is zero.

Broken frames: every frame is checked before it is decoded (its stated or header size against
the pixel limit, labeling/limits.py; an empty or 0x0 frame is refused) and then decoded in full
(a truncated JPEG is refused, not passed on with a grey tail). By default a broken colour or
depth frame stops the import with one line naming the bag, the topic, the message index and
its time; with `FrameOptions.skip_bad` it is skipped and that line goes to `on_warning`
instead (bag replay skips them always). A depth frame with no valid pixel (all zero, all NaN)
is not depth: the frame keeps none and `on_warning` says so.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.ros.bagfile import BagError, open_bag
from app.ros.camera_tf import StaticTransforms, camera_mount_from_tf
from app.ros.decode import (
    DEPTH_ENCODINGS,
    decode_compressed,
    decode_image,
    depth_to_mm,
    image_encoding,
    msg_field,
    odometry_pose,
    stamp_seconds,
    yaw_from_quaternion,
)
from app.ros.topics import COMPRESSED, GRID, IMAGE, TopicMap, detect_topics
from inference.camera import Intrinsics
from inference.intrinsics_io import from_camera_info

__all__ = ["BagFrame", "FrameOptions", "TopicMap", "detect_topics", "iter_frames", "read_map"]

BASE_FRAMES = ("base_link", "base_footprint")
WORLD_FRAMES = ("map", "odom")


@dataclass
class BagFrame:
    """One camera frame from a bag."""

    time: float  # seconds (header stamp)
    index: int  # position among the colour messages
    rgb: np.ndarray  # HxWx3 uint8
    encoded: bytes | None  # the original JPEG/PNG bytes of a CompressedImage, else None
    depth_mm: np.ndarray | None  # HxW uint16 millimetres
    intrinsics: Intrinsics | None
    pose: tuple[float, float, float] | None  # (x, y, yaw)
    mount: Any = None  # inference.camera.CameraMount from /tf_static, None when the bag has none
    mount_note: str = ""  # where `mount` came from, or why there is none


class _TfBuffer:
    """Enough of tf2 for a 2D robot: latest transform at or before t per (parent, child)."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, tuple[float, float, float]]] = {}
        self.dynamic: dict[str, tuple[str, list[float], list[tuple[float, float, float]]]] = {}

    def add(self, msg: Any, is_static: bool, fallback_t: float) -> None:
        for tr in getattr(msg, "transforms", None) or msg.get("transforms", []):
            parent = _frame(tr.header.frame_id if hasattr(tr, "header") else tr["header"]["frame_id"])
            child = _frame(tr.child_frame_id if hasattr(tr, "child_frame_id") else tr["child_frame_id"])
            t = stamp_seconds(tr) or fallback_t
            trans = tr.transform if hasattr(tr, "transform") else tr["transform"]
            tx = trans.translation if hasattr(trans, "translation") else trans["translation"]
            rot = trans.rotation if hasattr(trans, "rotation") else trans["rotation"]
            x = float(tx.x if hasattr(tx, "x") else tx["x"])
            y = float(tx.y if hasattr(tx, "y") else tx["y"])
            pose = (x, y, yaw_from_quaternion(rot))
            if is_static:
                self.static[child] = (parent, pose)
            else:
                entry = self.dynamic.setdefault(child, (parent, [], []))
                i = bisect.bisect(entry[1], t)
                entry[1].insert(i, t)
                entry[2].insert(i, pose)

    def _edge(self, child: str, t: float) -> tuple[str, tuple[float, float, float]] | None:
        if child in self.static:
            return self.static[child]
        if child in self.dynamic:
            parent, times, poses = self.dynamic[child]
            i = max(bisect.bisect(times, t) - 1, 0)
            return parent, poses[i]
        return None

    def lookup(self, t: float) -> tuple[float, float, float] | None:
        """Pose of the robot base in the map (or odom) frame at time t, composing the chain."""
        for base in BASE_FRAMES:
            frame, pose = base, (0.0, 0.0, 0.0)
            for _ in range(16):
                if frame in WORLD_FRAMES and frame != base:
                    if frame == "map" or not self._reaches_map(frame, t):
                        return pose
                edge = self._edge(frame, t)
                if edge is None:
                    break
                frame, parent_pose = edge[0], edge[1]
                pose = _compose(parent_pose, pose)
            if frame in WORLD_FRAMES and frame != base:
                return pose
        return None

    def _reaches_map(self, frame: str, t: float) -> bool:
        edge = self._edge(frame, t)
        return edge is not None and edge[0] == "map"


def _frame(name: str) -> str:
    return name.lstrip("/")


def _compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = np.cos(a[2]), np.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _nearest(times: list[float], t: float, tol: float) -> int | None:
    if not times:
        return None
    i = bisect.bisect_left(times, t)
    best = min((j for j in (i - 1, i) if 0 <= j < len(times)), key=lambda j: abs(times[j] - t))
    return best if abs(times[best] - t) <= tol else None


@dataclass
class FrameOptions:
    """Sampling and pairing settings (seconds)."""

    every: int = 1
    hz: float | None = None
    start: float | None = None  # seconds from the bag's first message
    end: float | None = None
    depth_tolerance_s: float = 0.05
    pose_tolerance_s: float = 0.1
    skip_bad: bool = False  # skip a broken frame (with a warning) instead of stopping

    def check(self) -> None:
        """Refuse settings that select nothing or make no sense, naming the option."""
        if self.every < 1:
            raise BagError(f"--every must be >= 1, got {self.every}")
        if self.hz is not None and not self.hz > 0:
            raise BagError(f"--hz must be > 0 frames per second, got {self.hz:g}")
        for name, v in (("--start", self.start), ("--end", self.end)):
            if v is not None and not v >= 0:
                raise BagError(f"{name} must be >= 0 seconds from the bag's start, got {v:g}")
        if self.start is not None and self.end is not None and self.end <= self.start:
            raise BagError(f"--end {self.end:g} must be after --start {self.start:g}")


def iter_frames(path: str | Path, topics: TopicMap | None = None,
                options: FrameOptions | None = None,
                on_total: Callable[[int], None] | None = None,
                on_warning: Callable[[str], None] | None = None,
                on_topics: Callable[[TopicMap], None] | None = None) -> Iterator[BagFrame]:
    """Yield the bag's colour frames, each paired with depth, intrinsics and pose.

    Two passes: the small streams (CameraInfo, odometry, tf, depth times) are indexed
    first, then colour frames are decoded one at a time, so memory stays one frame deep.
    `on_warning(line)` hears of skipped frames and depth frames without a valid pixel;
    `on_topics(topic_map)` of the topics chosen (and why, in its notes).
    """
    opt = options or FrameOptions()
    opt.check()
    warn = on_warning or (lambda _line: None)
    with open_bag(path) as reader:
        try:
            tm = detect_topics(list(reader.connections), topics)
        except BagError as e:  # name the bag: the user may be importing several
            raise BagError(f"{path}: {e}") from None
        if on_topics:
            on_topics(tm)
        t0 = reader.start_time / 1e9
        conns = {c.topic: c for c in reader.connections}

        def msgs(topic_names: list[str], tolerant: bool = False, quiet: bool = False):
            """(connection, bag time s, message); with `tolerant`, a message that cannot be
            deserialised is yielded as None (so indices stay those of the bag) and, unless
            `quiet` (a later pass over the same topic), named in a warning."""
            sel = [conns[t] for t in topic_names if t in conns]
            if not sel:  # an empty selection would mean "every connection" to rosbags
                return
            for k, (c, bag_t, raw) in enumerate(reader.messages(connections=sel)):
                try:
                    msg = reader.deserialize(raw, c.msgtype)
                except Exception as e:
                    line = (f"{path}: {c.topic} message {k} at {bag_t / 1e9 - t0:.3f} s "
                            f"cannot be decoded: {e}")
                    if not tolerant:
                        raise BagError(line) from e
                    if not quiet:
                        warn(f"skipped: {line}")
                    msg = None
                yield c, bag_t / 1e9, msg

        infos: list[tuple[float, Intrinsics]] = []
        odom_t: list[float] = []
        odom_p: list[tuple[float, float, float]] = []
        tf = _TfBuffer()
        static3d = StaticTransforms()
        small = [t for t in [tm.camera_info, tm.odometry, *tm.tf] if t]
        for c, bt, msg in msgs(small):
            t = stamp_seconds(msg) or bt
            if c.topic == tm.camera_info:
                infos.append((t, from_camera_info(msg, where=f"{path}: {c.topic}")))
            elif c.topic == tm.odometry:
                odom_t.append(t)
                odom_p.append(odometry_pose(msg))
            else:
                tf.add(msg, is_static=c.topic.endswith("tf_static"), fallback_t=bt)
                if c.topic.endswith("tf_static"):
                    static3d.add(msg)
        infos.sort(key=lambda x: x[0])
        order = np.argsort(odom_t) if odom_t else []
        odom_t = [odom_t[i] for i in order]
        odom_p = [odom_p[i] for i in order]

        depth_index: list[tuple[float, int]] = []  # (stamp, bag time ns) of each depth message
        if tm.depth:
            for c, bt, msg in msgs([tm.depth], tolerant=opt.skip_bad):
                if msg is None:
                    continue
                enc = image_encoding(msg) if c.msgtype == IMAGE else "compressed"
                if c.msgtype == IMAGE and enc not in DEPTH_ENCODINGS:
                    raise BagError(f"{path}: depth topic {c.topic} has encoding '{enc}', "
                                   f"expected one of {sorted(DEPTH_ENCODINGS)}")
                depth_index.append((stamp_seconds(msg) or bt, int(round(bt * 1e9))))
            depth_index.sort()
        depth_times = [d[0] for d in depth_index]

        colour_times, camera_frame = [], None
        for _, bt, m in msgs([tm.color], tolerant=opt.skip_bad):
            colour_times.append((bt if m is None else stamp_seconds(m) or bt, bt))
            if m is not None:
                camera_frame = camera_frame or str(msg_field(msg_field(m, "header"), "frame_id", default="") or "")
        mount, mount_note = camera_mount_from_tf(static3d, camera_frame)
        keep: list[int] = []
        last_t = -np.inf
        for i, (t, bt) in enumerate(colour_times):
            rel = bt - t0
            if opt.start is not None and rel < opt.start:
                continue
            if opt.end is not None and rel > opt.end:
                continue
            if i % opt.every:
                continue
            if opt.hz and t - last_t < 1.0 / opt.hz - 1e-9:
                continue
            keep.append(i)
            last_t = t
        if on_total:
            on_total(len(keep))
        wanted = set(keep)

        needed_depth: dict[int, int] = {}  # colour index -> depth message index
        for i in keep:
            j = _nearest(depth_times, colour_times[i][0], opt.depth_tolerance_s)
            if j is not None:
                needed_depth[i] = j
        depth_cache: dict[int, np.ndarray | None] = {}
        if needed_depth:
            want_bt = {depth_index[j][1]: j for j in set(needed_depth.values())}
            for c, bt, msg in msgs([tm.depth], tolerant=opt.skip_bad, quiet=True):
                j = want_bt.get(int(round(bt * 1e9)))
                if j is None or msg is None:
                    continue
                if c.msgtype != IMAGE:
                    raise BagError(f"{path}: compressed depth on {c.topic} is not supported; "
                                   "record raw 16UC1 or 32FC1 depth")
                where = f"{path}: {c.topic} message {j} at {bt - t0:.3f} s"
                try:
                    d = depth_to_mm(decode_image(msg, where))
                except BagError as e:
                    if not opt.skip_bad:
                        raise
                    warn(f"skipped depth: {e}")
                    d = None
                if d is not None and not d.any():
                    warn(f"{where}: depth has no valid pixel (all zero / NaN); its frame keeps no depth")
                    d = None
                depth_cache[j] = d

        for i, (c, bt, msg) in enumerate(msgs([tm.color], tolerant=opt.skip_bad, quiet=True)):
            if i not in wanted or msg is None:
                continue
            t = colour_times[i][0]
            where = f"{path}: {c.topic} message {i} at {bt - t0:.3f} s"
            try:
                if c.msgtype == COMPRESSED:
                    rgb, encoded = decode_compressed(msg, where)
                else:
                    rgb, encoded = decode_image(msg, where), None
                    if rgb.ndim != 3:
                        raise BagError(f"{where}: colour topic carries a depth encoding")
            except BagError as e:
                if not opt.skip_bad:
                    raise
                warn(f"skipped frame: {e}")
                continue
            depth = depth_cache.get(needed_depth[i]) if i in needed_depth else None
            if depth is not None and depth.shape != rgb.shape[:2]:
                raise BagError(f"{where}: depth {depth.shape[1]}x{depth.shape[0]} is not aligned "
                               f"with colour {rgb.shape[1]}x{rgb.shape[0]}")
            yield BagFrame(t, i, rgb, encoded, depth, _intrinsics_at(infos, t), _pose_at(
                odom_t, odom_p, tf, t, opt.pose_tolerance_s), mount, mount_note)


def _intrinsics_at(infos: list[tuple[float, Intrinsics]], t: float) -> Intrinsics | None:
    if not infos:
        return None
    times = [x[0] for x in infos]
    i = bisect.bisect_right(times, t) - 1
    return infos[i][1] if i >= 0 else infos[0][1]


def _pose_at(odom_t: list[float], odom_p: list, tf: _TfBuffer, t: float, tol: float):
    j = _nearest(odom_t, t, tol)
    if j is not None:
        return odom_p[j]
    return tf.lookup(t)


def read_map(path: str | Path, topic: str | None = None):
    """The bag's last nav_msgs/OccupancyGrid (the map the robot navigated with), or None.

    Returned as a maps.grid.OccupancyGrid so a replay can draw it under the robot.
    """
    import dataclasses

    from maps.mapserver import from_occupancy_grid_msg

    with open_bag(path) as reader:
        conns = [c for c in reader.connections if c.msgtype == GRID and (topic in (None, c.topic))]
        if not conns:  # (an empty selection would mean "every connection" to rosbags)
            return None
        last = None
        for c, _t, raw in reader.messages(connections=conns):
            last = reader.deserialize(raw, c.msgtype)
        if last is None:
            return None
        return from_occupancy_grid_msg(dataclasses.asdict(last))
