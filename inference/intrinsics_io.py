"""Camera intrinsics from the places they come from: our store, ROS CameraInfo, RealSense or
Open3D JSON files. Each reader checks what it reads and names the field at fault, because a
wrong focal length silently corrupts every distance downstream.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from inference.camera import Intrinsics
from labeling.errors import HazardnavError


class IntrinsicsError(HazardnavError):
    """Intrinsics could not be read; the message names the source and field."""


def _field(src: Any, *names: str) -> Any:
    """First present attribute/key among `names` (ROS 1 says K, ROS 2 says k)."""
    for n in names:
        if isinstance(src, Mapping):
            if n in src:
                return src[n]
        elif hasattr(src, n):
            return getattr(src, n)
    return None


def _finite(value: Any, field: str, where: str, positive: bool = False) -> float:
    """`value` as a finite float (and > 0 when `positive`); the error names the field."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise IntrinsicsError(f"{where}: field '{field}' is {value!r}, not a number") from None
    if not np.isfinite(f):
        raise IntrinsicsError(f"{where}: field '{field}' is not finite")
    if positive and f <= 0:
        raise IntrinsicsError(f"{where}: field '{field}' must be > 0, got {f}")
    return f


def _positive(value: Any, field: str, where: str) -> float:
    return _finite(value, field, where, positive=True)


def from_store(d: Mapping | str | None, where: str = "image intrinsics") -> Intrinsics:
    """The `images.intrinsics` JSON (dict or JSON text) as Intrinsics."""
    if d is None:
        raise IntrinsicsError(f"{where}: no intrinsics stored")
    if isinstance(d, str):
        try:
            d = json.loads(d)
        except json.JSONDecodeError as e:
            raise IntrinsicsError(f"{where}: not JSON ({e})") from None
    if not isinstance(d, Mapping):
        raise IntrinsicsError(f"{where}: expected an object, got {type(d).__name__}")
    for k in ("fx", "fy", "cx", "cy", "width", "height"):
        if k not in d:
            raise IntrinsicsError(f"{where}: field '{k}' missing")
    dist = d.get("distortion") or ()
    return Intrinsics(
        _positive(d["fx"], "fx", where), _positive(d["fy"], "fy", where),
        _finite(d["cx"], "cx", where), _finite(d["cy"], "cy", where),
        int(_positive(d["width"], "width", where)), int(_positive(d["height"], "height", where)),
        tuple(_finite(x, "distortion", where) for x in dist),
    )


def from_camera_info(msg: Any, where: str = "CameraInfo") -> Intrinsics:
    """A sensor_msgs/CameraInfo (ROS 1 `K`/`D` or ROS 2 `k`/`d`), as a message object, a
    rosbags-deserialised message or a plain dict (e.g. from rosbridge JSON)."""
    k = _field(msg, "K", "k")
    if k is None:
        raise IntrinsicsError(f"{where}: field 'K' missing")
    kk = np.asarray(k, dtype=float).reshape(-1)
    if kk.size != 9:
        raise IntrinsicsError(f"{where}: field 'K' must have 9 values, got {kk.size}")
    if not np.any(kk):
        raise IntrinsicsError(f"{where}: field 'K' is all zeros (camera not calibrated)")
    width, height = _field(msg, "width"), _field(msg, "height")
    if width is None or height is None:
        raise IntrinsicsError(f"{where}: field 'width'/'height' missing")
    dist = _field(msg, "D", "d")
    dist_t = tuple(float(x) for x in (np.asarray(dist, float).reshape(-1) if dist is not None else ()))
    return Intrinsics(
        _positive(kk[0], "K[0] (fx)", where), _positive(kk[4], "K[4] (fy)", where),
        _finite(kk[2], "K[2] (cx)", where), _finite(kk[5], "K[5] (cy)", where),
        int(_positive(width, "width", where)), int(_positive(height, "height", where)), dist_t,
    )


def from_json_dict(d: Mapping, where: str = "intrinsics JSON") -> Intrinsics:
    """RealSense (`fx, fy, ppx, ppy, width, height, coeffs`, possibly under a stream key like
    `color`), Open3D PinholeCameraIntrinsic (`intrinsic_matrix`, column-major), or our own
    store form."""
    if not isinstance(d, Mapping):
        raise IntrinsicsError(f"{where}: expected an object, got {type(d).__name__}")
    if "intrinsic_matrix" in d:
        m = np.asarray(d["intrinsic_matrix"], float).reshape(-1)
        if m.size != 9:
            raise IntrinsicsError(f"{where}: field 'intrinsic_matrix' must have 9 values")
        k = m.reshape(3, 3).T  # Open3D writes the matrix column-major
        for f in ("width", "height"):
            if f not in d:
                raise IntrinsicsError(f"{where}: field '{f}' missing")
        return Intrinsics(
            _positive(k[0, 0], "intrinsic_matrix fx", where), _positive(k[1, 1], "intrinsic_matrix fy", where),
            _finite(k[0, 2], "intrinsic_matrix cx", where), _finite(k[1, 2], "intrinsic_matrix cy", where),
            int(_positive(d["width"], "width", where)), int(_positive(d["height"], "height", where)),
        )
    if "ppx" in d:
        for f in ("fx", "fy", "ppy", "width", "height"):
            if f not in d:
                raise IntrinsicsError(f"{where}: field '{f}' missing")
        return Intrinsics(
            _positive(d["fx"], "fx", where), _positive(d["fy"], "fy", where),
            _finite(d["ppx"], "ppx", where), _finite(d["ppy"], "ppy", where),
            int(_positive(d["width"], "width", where)), int(_positive(d["height"], "height", where)),
            tuple(_finite(x, "coeffs", where) for x in (d.get("coeffs") or ())),
        )
    if "fx" in d:
        return from_store(d, where)
    if "K" in d or "k" in d:
        return from_camera_info(d, where)
    for key in ("color", "colour", "depth", "intrinsics"):
        if isinstance(d.get(key), Mapping):
            return from_json_dict(d[key], f"{where}: {key}")
    raise IntrinsicsError(
        f"{where}: no known intrinsics fields (expected fx/fy/ppx/ppy, intrinsic_matrix, or K)"
    )


def load_intrinsics_json(path: str | Path) -> Intrinsics:
    """Read a RealSense / Open3D / hazardnav intrinsics JSON file."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except FileNotFoundError:
        raise IntrinsicsError(f"{p}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise IntrinsicsError(f"{p}: not JSON ({e})") from None
    return from_json_dict(d, str(p))
