"""A live robot over rosbridge (v2 JSON protocol) through roslibpy.

`RosbridgeSource` subscribes to the camera, depth, CameraInfo and odometry topics and turns
them into the same `BagFrame`s a bag replay yields, so the Live map's pipeline does not care
where frames come from. It advertises `/hazardnav/hazards` (visualization_msgs/MarkerArray)
and `/hazardnav/zone` (std_msgs/String) to publish results back. roslibpy's factory
reconnects after a dropped connection and re-subscribes; the latest CameraInfo, depth and
pose are kept across the gap, so the map and pipeline state survive it.

Pairing on a live stream: each colour frame takes the latest depth message if it is within
`depth_tolerance_s` (0.1 s) of the frame's stamp, the latest CameraInfo, the latest pose.

The camera mount comes from /tf_static as for a bag (`app.ros.camera_tf`): the chain from the
colour image's frame_id to base_link, composed again whenever a new /tf_static message
arrives (robot_state_publisher latches it, so a late subscriber still gets it). A frame
carries the mount and a note saying where it came from or why there is none; the user's
--camera-* options win over it (`app.live.camera_source`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlparse

from app.ros.bagfile import BagError
from app.ros.camera_tf import StaticTransforms, camera_mount_from_tf
from app.ros.decode import (
    decode_compressed,
    decode_image,
    depth_to_mm,
    msg_field,
    odometry_pose,
    stamp_seconds,
)
from app.ros.frames import BagFrame
from inference.camera import Intrinsics
from inference.intrinsics_io import from_camera_info

log = logging.getLogger("hazardnav.ros")


@dataclass
class LiveTopics:
    """Topic names on the robot (RealSense + nav stack defaults); override per robot."""

    color: str = "/camera/color/image_raw/compressed"
    depth: str | None = "/camera/aligned_depth_to_color/image_raw"
    camera_info: str = "/camera/color/camera_info"
    odometry: str | None = "/odom"
    tf_static: str | None = "/tf_static"  # the camera mount (None: not subscribed)
    hazards_out: str = "/hazardnav/hazards"
    zone_out: str = "/hazardnav/zone"


def parse_url(url: str) -> tuple[str, int]:
    u = urlparse(url)
    if u.scheme not in ("ws", "wss") or not u.hostname:
        raise BagError(f"rosbridge URL must look like ws://HOST:9090, got '{url}'")
    return u.hostname, u.port or 9090


class RosbridgeSource:
    """Frames from a robot's rosbridge server; results published back to it."""

    def __init__(self, url: str, on_frame: Callable[[BagFrame], None],
                 topics: LiveTopics | None = None, depth_tolerance_s: float = 0.1) -> None:
        self.host, self.port = parse_url(url)
        self.topics = topics or LiveTopics()
        self.on_frame = on_frame
        self.depth_tolerance_s = depth_tolerance_s
        self._lock = threading.Lock()
        self._intrinsics: Intrinsics | None = None
        self._depth: tuple[float, object] | None = None
        self._pose: tuple[float, float, float] | None = None
        self._static = StaticTransforms()
        self._mounts: dict[str, tuple] = {}  # frame_id -> (mount, note), until the next /tf_static
        self._index = 0
        self.bad_frames = 0  # broken colour / depth messages dropped
        self._bad_logged = -1e9
        self.ros = None
        self._pubs: dict[str, object] = {}

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout: float = 10.0) -> None:
        import roslibpy

        self.ros = roslibpy.Ros(host=self.host, port=self.port)
        t = self.topics
        self._sub(t.camera_info, "sensor_msgs/CameraInfo", self._on_info)
        if t.odometry:
            self._sub(t.odometry, "nav_msgs/Odometry", self._on_odom)
        if t.tf_static:
            # queue 0: a latched topic's messages from several publishers arrive together
            self._sub(t.tf_static, "tf2_msgs/TFMessage", self._on_tf_static, queue_length=0)
        if t.depth:
            self._sub(t.depth, "sensor_msgs/Image", self._on_depth)
        colour_type = "sensor_msgs/CompressedImage" if t.color.endswith("compressed") else "sensor_msgs/Image"
        self._sub(t.color, colour_type, self._on_color)
        for name, mtype in ((t.hazards_out, "visualization_msgs/MarkerArray"),
                            (t.zone_out, "std_msgs/String")):
            pub = roslibpy.Topic(self.ros, name, mtype)
            pub.advertise()
            self._pubs[name] = pub
        try:
            self.ros.run(timeout=timeout)
        except Exception as e:
            raise BagError(f"cannot reach rosbridge at ws://{self.host}:{self.port}: {e}") from e

    def stop(self) -> None:
        if self.ros is not None:
            self.ros.close()

    @property
    def connected(self) -> bool:
        return bool(self.ros is not None and self.ros.is_connected)

    def _sub(self, name: str, mtype: str, cb: Callable[[dict], None], queue_length: int = 1) -> None:
        import roslibpy

        roslibpy.Topic(self.ros, name, mtype, queue_length=queue_length).subscribe(cb)

    # ------------------------------------------------------------------ inputs
    def _on_info(self, msg: dict) -> None:
        intr = from_camera_info(msg, where=f"rosbridge {self.topics.camera_info}")
        with self._lock:
            self._intrinsics = intr

    def _on_odom(self, msg: dict) -> None:
        pose = odometry_pose(msg)
        with self._lock:
            self._pose = pose

    def _on_tf_static(self, msg: dict) -> None:
        with self._lock:
            self._static.add(msg)
            self._mounts.clear()

    def _mount_for(self, frame_id: str) -> tuple:
        """(mount, note) of the optical frame `frame_id`; call with the lock held."""
        if frame_id not in self._mounts:
            if not self._static.edges:
                self._mounts[frame_id] = (None, f"no {self.topics.tf_static or '/tf_static'} received")
            else:
                self._mounts[frame_id] = camera_mount_from_tf(self._static, frame_id)
        return self._mounts[frame_id]

    def _bad(self, e: Exception) -> None:
        """A broken message (empty, 0x0, over the pixel limit, undecodable): counted, logged
        once a second at most, and dropped; a live stream goes on."""
        self.bad_frames += 1
        now = time.monotonic()
        if now - self._bad_logged >= 1.0:
            self._bad_logged = now
            log.warning("dropped a broken frame (%d so far): %s", self.bad_frames, e)

    def _on_depth(self, msg: dict) -> None:
        try:
            depth = depth_to_mm(decode_image(msg, f"rosbridge {self.topics.depth}"))
        except BagError as e:
            self._bad(e)
            return
        with self._lock:  # a frame with no valid pixel is no depth (all zero / NaN)
            self._depth = (stamp_seconds(msg) or time.time(), depth) if depth.any() else None

    def _on_color(self, msg: dict) -> None:
        where = f"rosbridge {self.topics.color}"
        t = stamp_seconds(msg) or time.time()
        try:
            if "format" in msg:
                rgb, encoded = decode_compressed(msg, where)
            else:
                rgb, encoded = decode_image(msg, where), None
        except BagError as e:
            self._bad(e)
            return
        with self._lock:
            depth = None
            if self._depth and abs(self._depth[0] - t) <= self.depth_tolerance_s:
                d = self._depth[1]
                depth = d if d.shape == rgb.shape[:2] else None
            frame_id = str(msg_field(msg_field(msg, "header", default={}), "frame_id", default="") or "")
            mount, note = self._mount_for(frame_id)
            frame = BagFrame(t, self._index, rgb, encoded, depth, self._intrinsics, self._pose, mount, note)
            self._index += 1
        self.on_frame(frame)

    # ------------------------------------------------------------------ outputs
    def publish_zone(self, zone: str | None, extra: dict | None = None) -> None:
        import json

        import roslibpy

        payload = {"zone": zone, **(extra or {})}
        self._pubs[self.topics.zone_out].publish(roslibpy.Message({"data": json.dumps(payload)}))

    def publish_hazards(self, hazards: list[dict], frame_id: str = "map") -> None:
        """hazards: dicts with x, y, z (metres in `frame_id`), label, zone."""
        import roslibpy

        colours = {"red": (1, 0.1, 0.1), "yellow": (1, 0.85, 0), "green": (0.1, 0.8, 0.2)}
        markers = []
        for i, h in enumerate(hazards):
            r, g, b = colours.get(h.get("zone"), (0.6, 0.6, 0.6))
            markers.append({
                "header": {"frame_id": frame_id}, "ns": "hazards", "id": i, "type": 2,
                "action": 0,
                "pose": {"position": {"x": h["x"], "y": h["y"], "z": h.get("z", 0.0)},
                         "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
                "scale": {"x": 0.3, "y": 0.3, "z": 0.3},
                "color": {"r": r, "g": g, "b": b, "a": 0.9},
                "lifetime": {"secs": 1, "nsecs": 0}, "text": h.get("label", ""),
            })
        self._pubs[self.topics.hazards_out].publish(roslibpy.Message({"markers": markers}))
