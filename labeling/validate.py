"""Validation and conversion of values handed to the store (no SQL, no Store state).

Shared by the store's mixins (labeling/store_*.py) and the import path: every checker either
returns the value in its stored form or raises labeling.errors.ValidationError with a message
that names what is wrong (and, through `where`/`what`, which image, box or stripe it is).
The media helpers at the end read, sniff and encode RGB and depth inputs into the bytes the
content-addressed media folder keeps.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labeling import media_input
from labeling.errors import ValidationError
from labeling.media_worker import read_file

IMAGE_SOURCES = ("import", "synthetic", "bag", "upload")
REVIEW_STATES = ("unreviewed", "accepted", "rejected", "corrected")
_COLOUR_RE = re.compile(r"^#[0-9a-fA-F]{6}$")
_EDGE_TOL = 0.01  # px: boxes this far outside the image (float round-off) are clamped
_NUM = (int, float)  # number types the import fast path takes as they are


def _now() -> float:
    return time.time()


def _dumps(value: Any) -> str | None:
    return None if value is None else json.dumps(value, default=_json_default)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _loads(row: dict, cols: Iterable[str]) -> dict:
    for c in cols:
        v = row.get(c)
        if isinstance(v, str):
            row[c] = json.loads(v)
    return row


def _intrinsics_dict(intrinsics: Any) -> dict | None:
    """Accept a dict or any object with `to_dict()` (inference.camera.Intrinsics)."""
    if intrinsics is None:
        return None
    if hasattr(intrinsics, "to_dict"):
        intrinsics = intrinsics.to_dict()
    if not isinstance(intrinsics, dict):
        raise ValidationError(f"intrinsics must be a dict with fx, fy, cx, cy, got {intrinsics!r}")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in intrinsics]
    if missing:
        raise ValidationError(f"intrinsics lack {', '.join(missing)}: {intrinsics!r}")
    out = dict(intrinsics)
    for k in ("fx", "fy", "cx", "cy"):
        try:
            out[k] = float(out[k])
        except (TypeError, ValueError):
            raise ValidationError(f"intrinsics field '{k}' is not a number: {out[k]!r}") from None
        if not math.isfinite(out[k]):
            raise ValidationError(f"intrinsics field '{k}' is not finite: {out[k]!r}")
    if out["fx"] <= 0 or out["fy"] <= 0:
        raise ValidationError(f"intrinsics fx, fy must be > 0, got {out['fx']}, {out['fy']}")
    out["distortion"] = [float(x) for x in (out.get("distortion") or [])]
    return out


def _pose_tuple(pose: Any) -> tuple[float | None, float | None, float | None]:
    if pose is None:
        return None, None, None
    vals: tuple[Any, ...]
    x: Any
    y: Any
    yaw: Any
    if isinstance(pose, dict):
        vals = (pose.get("x"), pose.get("y"), pose.get("yaw"))
    elif hasattr(pose, "yaw"):
        vals = (pose.x, pose.y, pose.yaw)
    else:
        vals = tuple(pose)
        if len(vals) != 3:
            raise ValidationError(f"pose must be (x, y, yaw), got {pose!r}")
    try:
        x, y, yaw = vals
        return float(x), float(y), float(yaw)
    except (TypeError, ValueError):
        raise ValidationError(f"pose must be three numbers (x, y, yaw), got {pose!r}") from None


def _check_choice(value: Any, allowed: Sequence[str], what: str) -> str:
    if value not in allowed:
        raise ValidationError(f"unknown {what} {value!r}: expected one of {', '.join(allowed)}")
    return value


def _check_box_source(source: Any) -> str:
    if source == "human" or (isinstance(source, str) and source.startswith("model:")
                             and len(source) > 6):
        return source
    raise ValidationError(f"unknown box source {source!r}: expected 'human' or 'model:<id>'")


def _box_coords(x1: Any, y1: Any, x2: Any, y2: Any, width: int, height: int,
                where: str) -> tuple[float, float, float, float]:
    """Validated (x1, y1, x2, y2) in pixels; `where` names the box in error messages."""
    try:
        c = [float(v) for v in (x1, y1, x2, y2)]
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: coordinates must be numbers, got "
                              f"({x1!r}, {y1!r}, {x2!r}, {y2!r})") from None
    if not all(math.isfinite(v) for v in c):
        raise ValidationError(f"{where}: coordinates must be finite, got {tuple(c)}")
    bx1, by1, bx2, by2 = c
    if not bx1 < bx2:
        raise ValidationError(f"{where}: x1={bx1:g} must be < x2={bx2:g}")
    if not by1 < by2:
        raise ValidationError(f"{where}: y1={by1:g} must be < y2={by2:g}")
    if bx1 < -_EDGE_TOL or by1 < -_EDGE_TOL or bx2 > width + _EDGE_TOL or by2 > height + _EDGE_TOL:
        raise ValidationError(
            f"{where}: box ({bx1:g}, {by1:g}, {bx2:g}, {by2:g}) is outside the "
            f"{width}x{height} image"
        )
    return max(bx1, 0.0), max(by1, 0.0), min(bx2, float(width)), min(by2, float(height))


def _check_fraction(v: Any, where: str) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: occlusion_fraction must be a number, got {v!r}") from None
    if not 0.0 <= f <= 1.0:
        raise ValidationError(f"{where}: occlusion_fraction must be in [0, 1], got {f}")
    return f


def _check_score(v: Any, where: str) -> float | None:
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: score must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValidationError(f"{where}: score must be finite, got {f}")
    return f



def _check_stixel_row(row: Any, height: int, where: str) -> int | None:
    if row is None:
        return None
    if isinstance(row, float) and math.isnan(row):
        return None
    try:
        r = int(row)
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: obstacle row must be an integer or None, "
                              f"got {row!r}") from None
    if r != row or not 0 <= r < height:
        raise ValidationError(f"{where}: obstacle row {row!r} is outside 0..{height - 1}")
    return r


def _check_class_name(name: Any) -> str:
    if not isinstance(name, str) or not name.strip():
        raise ValidationError(f"class name must be a non-empty string, got {name!r}")
    return name.strip()


def _check_colour(colour: str) -> None:
    if not isinstance(colour, str) or not _COLOUR_RE.match(colour):
        raise ValidationError(f"colour must be '#rrggbb', got {colour!r}")


def _check_depth_scale(scale: Any, what: str) -> float:
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: depth_scale must be a number, got {scale!r}") from None
    if not (math.isfinite(s) and s > 0):
        raise ValidationError(f"{what}: depth_scale must be > 0 (units per metre), got {scale!r}")
    return s


def _check_meta(meta: Any, what: str) -> str | None:
    """An image's meta as the JSON the store keeps: a dict of JSON values, or None. Checked
    before anything is written, so a bad value names its image and stores nothing."""
    if meta is None:
        return None
    if not isinstance(meta, dict):
        raise ValidationError(f"{what}: meta must be a dict, got {type(meta).__name__}")
    try:
        return json.dumps(meta, default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValidationError(f"{what}: meta is not JSON: {e}") from None


def _read_path(p: str | Path, what: str) -> bytes:
    try:
        return read_file(os.fspath(p))
    except FileNotFoundError:
        raise ValidationError(f"{what}: file {p} does not exist") from None
    except OSError as e:
        raise ValidationError(f"{what}: cannot read {p}: {e.strerror}") from None


def _rgb_bytes(rgb: Any, what: str) -> tuple[bytes, str, tuple[int, int]]:
    """(encoded bytes as stored, extension, (width, height)): labeling.media_input.rgb_input
    (sniffed, pixel limit from the header, then decoded in full)."""
    return media_input.rgb_input(rgb, what)


def _depth_bytes(depth: Any, scale: float, size: tuple[int, int], what: str) -> bytes:
    """16-bit PNG bytes of the depth, checked whole and the image's size
    (labeling.media_input.depth_input)."""
    return media_input.depth_input(depth, scale, size, what)
