"""Camera intrinsics files, in every form real datasets and tools write them: ONE parser.

Every command that takes `--intrinsics FILE` (`import rgbd`, `mount`, `distance`, `bag
import`, `bag replay`, `live`) reads the file here, so a file one command accepts, all accept.
Forms (which one is told by the content, not the file name):
- JSON `{"fx", "fy", "cx", "cy"[, "width", "height", "distortion"|"dist"|"coeffs"|"D"]}`;
  RealSense's `ppx`/`ppy` for cx/cy, and a RealSense dump's stream key (`color`, `depth`...);
- JSON `"K"` (or `"k"`, `"camera_matrix"`): a 3x3 matrix, nested rows or 9 numbers row-major;
  a ROS CameraInfo as JSON (rosbridge: `k`, `d`, `width`, `height`) is this form;
- JSON Open3D `intrinsic_matrix` (9 numbers, COLUMN-major, as Open3D writes it) with width and
  height, also inside Open3D's PinholeCameraParameters (`{"intrinsic": {...}}`);
- ROS CameraInfo YAML: camera_calibration's `image_width`, `image_height`, `camera_matrix:
  {rows, cols, data}`, `distortion_coefficients: {data}`, or a `ros2 topic echo` dump
  (`width`, `height`, `k: [...]`, `d: [...]`; the first document of several);
- text: a 3x3 matrix K, three rows of three numbers (7-Scenes / 3DMatch `camera-intrinsics.txt`).
The image size is optional (a 3x3 text matrix has none): the caller takes it from the image.
Every problem is an ImportFormatError naming the file and the field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from labeling.errors import ImportFormatError
from labeling.formats.common import as_number, load_json, read_text

_DIST_KEYS = ("distortion", "dist", "coeffs", "D", "d", "distortion_coefficients")
_STREAM_KEYS = ("color", "colour", "rgb", "depth", "intrinsics", "intrinsic", "camera")


def read_intrinsics_file(path: Path) -> dict:
    """{"fx", "fy", "cx", "cy", "distortion": [...], and "width", "height" when the file has
    them} from any of the forms in the module docstring."""
    path = Path(path)
    text = read_text(path).strip()
    if not text:
        raise ImportFormatError(path, None, "empty intrinsics file")
    if text[0] in "{[":
        doc = load_json(path)
    elif _is_matrix_text(text):
        return _from_matrix_text(path, text)
    else:
        doc = _load_yaml(path, text)
    if not isinstance(doc, dict):
        raise ImportFormatError(path, None, "no intrinsics found (expected an object with fx/fy/cx/cy, "
                                "K or intrinsic_matrix, a CameraInfo YAML, or a 3x3 matrix as text)")
    return from_mapping(doc, path)


def from_mapping(doc: dict, path: Path | str, prefix: str = "") -> dict:
    """The intrinsics of a parsed JSON / YAML object (see the module docstring)."""
    out: dict[str, Any]
    if "intrinsic_matrix" in doc:
        m = _numbers(doc["intrinsic_matrix"], 9, path, f"{prefix}intrinsic_matrix",
                     "expected 9 numbers (column-major 3x3)")
        out = {"fx": m[0], "fy": m[4], "cx": m[6], "cy": m[7]}
    elif any(k in doc for k in ("K", "k", "camera_matrix")):
        key = next(k for k in ("K", "k", "camera_matrix") if k in doc)
        k = doc[key]
        if isinstance(k, dict) and "data" in k:  # camera_calibration: {rows: 3, cols: 3, data: [...]}
            k = k["data"]
        m = _numbers(k, 9, path, f"{prefix}{key}", "expected a 3x3 matrix (row-major)")
        out = {"fx": m[0], "fy": m[4], "cx": m[2], "cy": m[5]}
    elif "fx" in doc or "ppx" in doc:
        out = {}
        realsense = "ppx" in doc  # RealSense names the principal point ppx, ppy
        for key in ("fx", "fy", "cx", "cy"):
            field = {"cx": "ppx", "cy": "ppy"}.get(key, key) if realsense else key
            if field not in doc:
                need = "fx, fy, ppx, ppy" if realsense else "fx, fy, cx, cy"
                raise ImportFormatError(path, f"{prefix}{field}", f"missing (need {need})")
            out[key] = as_number(doc[field], path, f"{prefix}{field}")
    else:
        for key in _STREAM_KEYS:  # RealSense dumps: {"color": {...}, "depth": {...}}
            if isinstance(doc.get(key), dict):
                return from_mapping(doc[key], path, f"{prefix}{key}.")
        raise ImportFormatError(path, prefix.rstrip(".") or None,
                                "missing intrinsics: need fx/fy/cx/cy (or ppx/ppy), K, camera_matrix "
                                "or intrinsic_matrix")
    for key, alts in (("width", ("width", "image_width")), ("height", ("height", "image_height"))):
        size_key = next((a for a in alts if a in doc), None)
        if size_key is not None and doc[size_key] not in (None, 0):  # CameraInfo: 0 when unset
            v = as_number(doc[size_key], path, f"{prefix}{size_key}")
            if v <= 0 or v != int(v):
                raise ImportFormatError(path, f"{prefix}{size_key}",
                                        f"expected a positive integer, got {doc[size_key]!r}")
            out[key] = int(v)
    for key in ("fx", "fy"):
        if out[key] <= 0:
            raise ImportFormatError(path, f"{prefix}{key}", f"focal length must be > 0, got {out[key]:g}")
    dist_key = next((k for k in _DIST_KEYS if k in doc), None)
    dist = doc[dist_key] if dist_key is not None else None
    if isinstance(dist, dict) and "data" in dist:
        dist = dist["data"]
    if dist is None:
        out["distortion"] = []
    elif isinstance(dist, list):
        out["distortion"] = [as_number(v, path, f"{prefix}{dist_key}[{i}]")
                             for i, v in enumerate(dist)]
    else:
        raise ImportFormatError(path, f"{prefix}{dist_key}", "expected a list of numbers")
    return out


def _numbers(v: Any, n: int, path: Path | str, field: str, msg: str) -> list[float]:
    if isinstance(v, list) and v and all(isinstance(r, list) for r in v):
        v = [x for r in v for x in r]
    if not isinstance(v, list) or len(v) != n:
        raise ImportFormatError(path, field, msg)
    return [as_number(x, path, f"{field}[{i}]") for i, x in enumerate(v)]


def _is_matrix_text(text: str) -> bool:
    """Only numbers (and commas, brackets, semicolons) in the text: a matrix written as text."""
    body = text.replace(",", " ").replace(";", " ").replace("[", " ").replace("]", " ")
    tokens = body.split()
    try:
        [float(t) for t in tokens]
    except ValueError:
        return False
    return bool(tokens)


def _from_matrix_text(path: Path, text: str) -> dict:
    body = text.replace(",", " ").replace(";", " ").replace("[", " ").replace("]", " ")
    vals = [float(t) for t in body.split()]
    if len(vals) != 9:
        raise ImportFormatError(path, None, f"a camera matrix as text needs 9 numbers (3 rows of 3), got {len(vals)}")
    if any(not math.isfinite(v) for v in vals):
        raise ImportFormatError(path, None, "camera matrix holds a number that is not finite")
    if abs(vals[6]) > 1e-9 or abs(vals[7]) > 1e-9 or abs(vals[8] - 1.0) > 1e-6:
        raise ImportFormatError(path, None, "the last row of K must be 0 0 1 (is this a 3x3 camera matrix?)")
    if vals[0] <= 0 or vals[4] <= 0:
        raise ImportFormatError(path, "fx" if vals[0] <= 0 else "fy", "focal length must be > 0")
    return {"fx": vals[0], "fy": vals[4], "cx": vals[2], "cy": vals[5], "distortion": []}


def _load_yaml(path: Path, text: str) -> Any:
    try:
        docs = [d for d in yaml.safe_load_all(text) if d is not None]
    except yaml.YAMLError as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ImportFormatError(path, None, f"not JSON, YAML or a 3x3 matrix: {first}") from None
    return docs[0] if docs else None

