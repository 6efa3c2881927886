"""Write real ROS 1 / ROS 2 bags with rosbags' writers, for tests of the bag readers.

Frames are small synthetic colour + depth images whose content encodes their index, so a
test can check that pairing picked the right depth for each colour frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


@dataclass
class BagSpec:
    frames: int = 6
    width: int = 64
    height: int = 48
    hz: float = 10.0
    compressed: bool = False
    depth: str | None = "16UC1"  # "16UC1", "32FC1" or None
    camera_info_every: int = 0  # 0: one latched CameraInfo before the first frame
    odometry: bool = True
    tf: bool = False
    grid: bool = False
    t0: float = 1000.0
    # /tf_static base_link -> camera_link -> camera_color_optical_frame: (height m, pitch deg down,
    # forward m, yaw deg); None = no static transforms
    camera_tf: tuple[float, float, float, float] | None = None
    jpeg: bool = False  # compressed frames as JPEG (else PNG)
    # frame index -> how its colour message is broken: "truncated" (half the encoded bytes),
    # "empty" (no data), "zero" (0x0), "huge" (states 20000x20000: a forged PNG header or raw size)
    broken: dict[int, str] | None = None
    zero_depth: tuple[int, ...] = ()  # frames whose depth is all zero (no reading)
    empty_raw_twin: bool = False  # also a raw colour topic with no messages (a compressed bag's twin)
    color: bool = True  # False: no camera topics at all (an odometry / tf bag)


def forged_png(w: int, h: int) -> bytes:
    """A PNG whose header states w x h pixels with almost no data after it (a decompression
    bomb's header, without the gigabytes)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b"")


def frame_rgb(i: int, w: int, h: int) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = (i * 37) % 256
    img[..., 1] = np.arange(w, dtype=np.uint8)[None, :]
    img[..., 2] = 200
    return img


def frame_depth_mm(i: int, w: int, h: int) -> np.ndarray:
    return np.full((h, w), 1000 + 100 * i, np.uint16)


def pose_at(i: int) -> tuple[float, float, float]:
    return 0.1 * i, 0.05 * i, 0.1 * i


def _stamp(ts, t: float):
    Time = ts.types["builtin_interfaces/msg/Time"]
    sec = int(t)
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))


def write_bag(path: Path, spec: BagSpec, *, ros2: bool = False, mcap: bool = False) -> Path:
    """Write a bag (ROS1 file or ROS2 folder, its storage SQLite or, with `mcap`, MCAP)
    following `spec`; returns its path."""
    ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in ts.fielddefs:  # noetic's store lacks it
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                       "tf2_msgs/msg/TFMessage"))
    T = ts.types
    Header = T["std_msgs/msg/Header"]
    ser = ts.serialize_cdr if ros2 else ts.serialize_ros1
    if ros2:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3)
    else:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    seq = {"n": 0}

    def header(t: float, frame: str):
        seq["n"] += 1
        kw = {"stamp": _stamp(ts, t), "frame_id": frame}
        if not ros2:
            kw["seq"] = seq["n"]
        return Header(**kw)

    with writer:
        c_img = writer.add_connection(
            "/camera/color/image_raw/compressed" if spec.compressed else "/camera/color/image_raw",
            "sensor_msgs/msg/CompressedImage" if spec.compressed else "sensor_msgs/msg/Image",
            typestore=ts) if spec.color else None
        if spec.empty_raw_twin:
            writer.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_info = (writer.add_connection("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo",
                                        typestore=ts) if spec.color else None)
        c_depth = (writer.add_connection("/camera/aligned_depth_to_color/image_raw",
                                         "sensor_msgs/msg/Image", typestore=ts)
                   if spec.depth and spec.color else None)
        c_odom = (writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
                  if spec.odometry else None)
        c_tf = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts) if spec.tf else None
        c_grid = (writer.add_connection("/map", "nav_msgs/msg/OccupancyGrid", typestore=ts)
                  if spec.grid else None)
        c_static = (writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
                    if spec.camera_tf else None)

        def write(conn, t: float, msg) -> None:
            if conn is not None:  # (a part the spec leaves out)
                writer.write(conn, int(round(t * 1e9)), ser(msg, conn.msgtype))

        def info_msg(t: float):
            k = np.array([60.0, 0, spec.width / 2, 0, 60.0, spec.height / 2, 0, 0, 1])
            p = np.array([60.0, 0, spec.width / 2, 0, 0, 60.0, spec.height / 2, 0, 0, 0, 1, 0])
            roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                        do_rectify=False)
            kw = dict(header=header(t, "camera_color_optical_frame"), height=spec.height,
                      width=spec.width, distortion_model="plumb_bob", binning_x=0, binning_y=0,
                      roi=roi)
            if ros2:
                kw.update(d=np.zeros(5), k=k, r=np.eye(3).ravel(), p=p)
            else:
                kw.update(D=np.zeros(5), K=k, R=np.eye(3).ravel(), P=p)
            return T["sensor_msgs/msg/CameraInfo"](**kw)

        if spec.grid:
            info = T["nav_msgs/msg/MapMetaData"](
                map_load_time=_stamp(ts, spec.t0), resolution=0.05, width=4, height=3,
                origin=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=-1.0, y=-2.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
            data = np.array([0, 0, 100, -1, 0, 100, 0, 0, -1, -1, 0, 100], np.int8)
            write(c_grid, spec.t0 - 0.5, T["nav_msgs/msg/OccupancyGrid"](
                header=header(spec.t0 - 0.5, "map"), info=info, data=data))
        if spec.camera_info_every == 0:
            write(c_info, spec.t0 - 0.2, info_msg(spec.t0 - 0.2))
        if spec.camera_tf:
            h, pitch_deg, fwd, yaw_deg = spec.camera_tf
            p, yw = math.radians(pitch_deg) / 2, math.radians(yaw_deg) / 2
            # yaw about z, then pitch about the new y (positive pitch looks down, as REP-103 has it)
            q_link = (-math.sin(p) * math.sin(yw), math.sin(p) * math.cos(yw), math.cos(p) * math.sin(yw),
                      math.cos(p) * math.cos(yw))

            def tr(parent: str, child: str, xyz, q):
                return T["geometry_msgs/msg/TransformStamped"](
                    header=header(spec.t0 - 0.3, parent), child_frame_id=child,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                        rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))

            write(c_static, spec.t0 - 0.3, T["tf2_msgs/msg/TFMessage"](transforms=[
                tr("base_link", "camera_link", (fwd, 0.0, h), q_link),
                tr("camera_link", "camera_color_optical_frame", (0.0, 0.015, 0.0), (-0.5, 0.5, -0.5, 0.5))]))
        for i in range(spec.frames):
            t = spec.t0 + i / spec.hz
            if spec.camera_info_every and i % spec.camera_info_every == 0:
                write(c_info, t, info_msg(t))
            rgb = frame_rgb(i, spec.width, spec.height)
            how = (spec.broken or {}).get(i)
            if spec.compressed:
                ok, enc = cv2.imencode(".jpg" if spec.jpeg else ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                assert ok
                data = enc.tobytes()
                data = {"truncated": data[: len(data) // 2], "empty": b"", "zero": b"",
                        "huge": forged_png(20000, 20000)}.get(how, data)
                msg = T["sensor_msgs/msg/CompressedImage"](
                    header=header(t, "camera_color_optical_frame"), format="jpeg" if spec.jpeg else "png",
                    data=np.frombuffer(data, np.uint8))
            else:
                w, h, flat = spec.width, spec.height, rgb.reshape(-1)
                if how in ("zero", "empty"):
                    w, h, flat = 0, 0, np.zeros(0, np.uint8)
                elif how == "huge":
                    w = h = 20000
                elif how == "truncated":
                    flat = flat[: flat.size // 2]
                msg = T["sensor_msgs/msg/Image"](
                    header=header(t, "camera_color_optical_frame"), height=h,
                    width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=flat)
            write(c_img, t, msg)
            if spec.depth and spec.color:
                td = t + 0.004  # depth arrives a few ms after colour, as on a RealSense
                d = frame_depth_mm(i, spec.width, spec.height) * (i not in spec.zero_depth)
                if spec.depth == "32FC1":
                    raw, step = (d.astype(np.float32) / 1000.0).view(np.uint8).reshape(-1), spec.width * 4
                else:
                    raw, step = d.view(np.uint8).reshape(-1), spec.width * 2
                write(c_depth, td, T["sensor_msgs/msg/Image"](
                    header=header(td, "camera_color_optical_frame"), height=spec.height,
                    width=spec.width, encoding=spec.depth, is_bigendian=0, step=step, data=raw))
            x, y, yaw = pose_at(i)
            q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
            if spec.odometry:
                pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                                   orientation=q)
                twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                     angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
                write(c_odom, t + 0.01, T["nav_msgs/msg/Odometry"](
                    header=header(t + 0.01, "odom"), child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36))))
            if spec.tf:
                tr = T["geometry_msgs/msg/TransformStamped"](
                    header=header(t, "odom"), child_frame_id="base_link",
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0), rotation=q))
                write(c_tf, t, T["tf2_msgs/msg/TFMessage"](transforms=[tr]))
    return path
