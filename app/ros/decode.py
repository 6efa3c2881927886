"""ROS messages (as rosbags deserialises them, or as rosbridge JSON dicts) to numpy and poses.

Field names differ between ROS 1 and ROS 2 only in case (`K` vs `k`) and in stamp layout
(`secs/nsecs` vs `sec/nanosec`); `msg_field` hides both so one decoder serves bags and rosbridge.
"""

from __future__ import annotations

import base64
import io
import math
from typing import Any

import cv2
import numpy as np

from app.ros.bagfile import BagError
from labeling.errors import ValidationError
from labeling.limits import check_pixels

COLOR_ENCODINGS = {"rgb8", "bgr8", "rgba8", "bgra8", "mono8", "yuv422", "uyvy", "yuyv"}
DEPTH_ENCODINGS = {"16UC1", "mono16", "32FC1"}


def msg_field(msg: Any, *names: str, default: Any = None) -> Any:
    """The first of `names` present on a message (rosbags object or rosbridge dict)."""
    for n in names:
        if isinstance(msg, dict):
            if n in msg:
                return msg[n]
        elif hasattr(msg, n):
            return getattr(msg, n)
    return default


def stamp_seconds(msg: Any) -> float | None:
    """header.stamp in seconds, or None when the message has no (or a zero) stamp."""
    header = msg_field(msg, "header")
    stamp = msg_field(header, "stamp") if header is not None else None
    if stamp is None:
        return None
    sec = msg_field(stamp, "sec", "secs", default=0)
    nsec = msg_field(stamp, "nanosec", "nsecs", default=0)
    t = float(sec) + float(nsec) * 1e-9
    return t if t > 0 else None


def _buffer(data: Any) -> bytes | np.ndarray:
    if isinstance(data, str):  # rosbridge sends uint8[] as base64
        return base64.b64decode(data)
    return data


def image_encoding(msg: Any) -> str:
    return str(msg_field(msg, "encoding", default="")).strip()


def _limit(w: int, h: int, where: str) -> None:
    """The pixel limit (labeling/limits.py), checked from the message's stated size before any
    decoding: a 20000x20000 frame decoded in full took 2.45 GB. An empty frame is refused too."""
    try:
        check_pixels(w, h, "frame")
    except ValidationError as e:
        raise BagError(f"{where}: {str(e).removeprefix('frame: ')}") from None


def decode_image(msg: Any, where: str) -> np.ndarray:
    """sensor_msgs/Image to an RGB uint8 array (colour encodings) or a depth array
    (16UC1/mono16 -> uint16, 32FC1 -> float32 metres). Honours `step` padding and endianness."""
    enc = image_encoding(msg)
    try:
        h, w = int(msg_field(msg, "height", default=0)), int(msg_field(msg, "width", default=0))
        step = int(msg_field(msg, "step", default=0))
    except (TypeError, ValueError):
        raise BagError(f"{where}: width/height/step are not numbers") from None
    _limit(w, h, where)
    big = bool(msg_field(msg, "is_bigendian", default=False))
    buf = np.frombuffer(_buffer(msg_field(msg, "data")), dtype=np.uint8)
    if enc in ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3"):
        ch = {"rgb8": 3, "bgr8": 3, "8UC3": 3, "rgba8": 4, "bgra8": 4}.get(enc, 1)
        rows = _rows(buf, h, w * ch, step, where)
        img = rows.reshape(h, w, ch) if ch > 1 else rows.reshape(h, w)
        if enc in ("bgr8", "8UC3"):
            return np.ascontiguousarray(img[..., ::-1])
        if enc == "rgba8":
            return np.ascontiguousarray(img[..., :3])
        if enc == "bgra8":
            return np.ascontiguousarray(img[..., 2::-1])
        if ch == 1:
            return np.repeat(img[..., None], 3, axis=2)
        return np.ascontiguousarray(img)
    if enc in ("yuv422", "uyvy", "yuyv"):
        rows = _rows(buf, h, w * 2, step, where).reshape(h, w, 2)
        code = cv2.COLOR_YUV2RGB_YUYV if enc == "yuyv" else cv2.COLOR_YUV2RGB_UYVY
        return cv2.cvtColor(np.ascontiguousarray(rows), code)
    if enc in ("16UC1", "mono16"):
        rows = _rows(buf, h, w * 2, step, where)
        return rows.view(">u2" if big else "<u2").reshape(h, w).astype(np.uint16)
    if enc == "32FC1":
        rows = _rows(buf, h, w * 4, step, where)
        return rows.view(">f4" if big else "<f4").reshape(h, w).astype(np.float32)
    raise BagError(f"{where}: unsupported image encoding '{enc}' (supported: "
                   f"{', '.join(sorted(COLOR_ENCODINGS | DEPTH_ENCODINGS))})")


def _rows(buf: np.ndarray, h: int, row_bytes: int, step: int, where: str) -> np.ndarray:
    step = step or row_bytes
    if step < row_bytes or buf.size < step * (h - 1) + row_bytes:
        raise BagError(f"{where}: image data is {buf.size} bytes, too short for "
                       f"{h} rows of {row_bytes} bytes (step {step})")
    if step == row_bytes:
        return buf[: h * row_bytes].reshape(h, row_bytes)
    return np.lib.stride_tricks.as_strided(buf, (h, row_bytes), (step, 1)).copy()


def decode_compressed(msg: Any, where: str) -> tuple[np.ndarray, bytes]:
    """sensor_msgs/CompressedImage to (RGB array, the original encoded bytes). The size is read
    from the header and checked against the pixel limit first; then the frame is decoded in
    full, and a truncated or damaged one is refused (OpenCV would return it with a grey tail)."""
    from labeling.formats.common import open_lazily

    raw = bytes(_buffer(msg_field(msg, "data")))
    fmt = msg_field(msg, "format", default="?")
    if not raw:
        raise BagError(f"{where}: compressed image (format '{fmt}') is empty (0 bytes)")
    try:
        with open_lazily(io.BytesIO(raw)) as im:
            _limit(im.size[0], im.size[1], where)
            im.load()
            rgb = np.asarray(im.convert("RGB"))
    except BagError:
        raise
    except Exception as e:  # PIL raises many types for broken data; all mean "not an image"
        raise BagError(f"{where}: compressed image (format '{fmt}') could not be decoded "
                       f"({type(e).__name__}: {e})") from None
    return np.ascontiguousarray(rgb), raw


def yaw_from_quaternion(q: Any) -> float:
    x, y, z, w = (float(msg_field(q, k, default=0.0)) for k in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def odometry_pose(msg: Any) -> tuple[float, float, float]:
    """nav_msgs/Odometry to (x, y, yaw) in its header frame."""
    pose = msg_field(msg_field(msg, "pose"), "pose")
    pos, ori = msg_field(pose, "position"), msg_field(pose, "orientation")
    return float(msg_field(pos, "x")), float(msg_field(pos, "y")), yaw_from_quaternion(ori)


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """A decoded depth image to uint16 millimetres (0 = no return; 32FC1's NaN and inf too)."""
    if depth.dtype == np.uint16:
        return depth
    d = np.asarray(depth, np.float32)
    ok = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape, np.uint16)
    out[ok] = np.clip(np.round(d[ok] * 1000.0), 1, 65535).astype(np.uint16)
    return out
