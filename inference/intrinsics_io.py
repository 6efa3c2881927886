"""Camera intrinsics from the places they come from: our store, ROS CameraInfo, and files
(`load_intrinsics`: every form labeling/formats/intrinsics.py reads, the one parser all
commands share). Each reader checks what it reads and names the field at fault, because a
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
    """A parsed intrinsics object in any JSON form `load_intrinsics` reads (RealSense, Open3D,
    K, fx/fy/cx/cy, hazardnav's store form), with its image size."""
    from labeling.errors import ImportFormatError
    from labeling.formats.intrinsics import from_mapping

    if not isinstance(d, Mapping):
        raise IntrinsicsError(f"{where}: expected an object, got {type(d).__name__}")
    try:
        out = from_mapping(dict(d), where)
    except ImportFormatError as e:
        raise IntrinsicsError(str(e)) from None
    return from_store(out, where)


def load_intrinsics(path: str | Path, width: int | None = None, height: int | None = None) -> Intrinsics:
    """Intrinsics from a file in any form every command accepts (labeling/formats/intrinsics.py:
    JSON fx/fy/cx/cy or K or intrinsic_matrix, ROS CameraInfo YAML, a 3x3 matrix as text).
    `width`/`height` (the image's) fill in a size the file does not give; a file that gives
    another size than the image's is refused, naming both."""
    from labeling.errors import ImportFormatError
    from labeling.formats.intrinsics import read_intrinsics_file

    p = Path(path)
    try:
        d = read_intrinsics_file(p)
    except ImportFormatError as e:
        raise IntrinsicsError(str(e)) from None
    w, h = d.get("width"), d.get("height")
    if w is None or h is None:
        if width is None or height is None:
            raise IntrinsicsError(f"{p}: field 'width'/'height' missing (the file gives no image "
                                  "size and there is no image to take it from)")
        w, h = width, height
    elif width is not None and height is not None and (w, h) != (width, height):
        raise IntrinsicsError(f"{p}: intrinsics are for {w}x{h} but the image is {width}x{height}")
    return from_store({**d, "width": w, "height": h}, str(p))


def load_intrinsics_json(path: str | Path, width: int | None = None, height: int | None = None) -> Intrinsics:
    """Read an intrinsics file (any accepted form; the name is kept for callers)."""
    return load_intrinsics(path, width, height)
