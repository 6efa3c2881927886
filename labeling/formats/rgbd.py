"""RGB-D frames (colour + depth pairs) -> records (images without boxes, with depth).

The layouts found (TUM lists, Open3D rgbd.match, color/ + depth/ folders, Microsoft 7-Scenes /
3DMatch `frame-N.color|depth|pose`, flat `<key>_color|_depth` pairs) and the way to name the
parts of any other layout by hand (`parts`: colour, depth and pose patterns with `{id}`) are in
labeling/formats/rgbd_layouts.py. A pose file (4x4 camera-to-world) becomes the image's robot
pose (x, y, yaw) in the map frame (`world_up` says which axis of the pose world is up: "-y"
for 7-Scenes' KinectFusion world, "z" for a motion-capture world) and the whole matrix is kept
in the image's meta (`camera_to_world`, `world_up`), which `hazardnav mount` reads.

Depth is stored as a 16-bit PNG whose values / `depth_scale` are metres. Encodings found in the
wild are handled per file (`depth_format="auto"`):
- 16-bit PNG / PGM in millimetres (default scale 1000) or TUM (5000): kept as is; 65535 is "no
  reading" (7-Scenes writes it; no 16-bit camera measures 65.5 m) and is stored as 0;
- SUN RGB-D (files named SUN_*): bit-rotated millimetres d = (v >> 3) | (v << 13), decoded;
- NYU Depth v2 raw (files named NYU_*): byte-swapped Kinect disparity, converted with
  NYU's toolbox formula 351.3 / (1092.5 - raw) metres (raw >= 1084 = no reading);
- 32-bit float (TIFF / .npy): metres, converted to millimetres; NaN / inf are no reading;
- 8-bit depth is refused: it cannot hold metric depth (error names the file and its mode).
A depth frame with no valid pixel at all (all zero, all 65535, all NaN) is not stored as if it
were depth: the image keeps no depth and a warning names the file.
Intrinsics come from a file in any form labeling/formats/intrinsics.py reads (`intrinsics`
argument, else `intrinsics.json`, `camera_intrinsic.json`, `camera_intrinsics.json` or
7-Scenes / 3DMatch `camera-intrinsics.txt` in the folder or above a sequence folder).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    check_split,
    image_size,
    open_lazily,
    pixel_limit,
    report,
)
from labeling.formats.intrinsics import read_intrinsics_file
from labeling.formats.rgbd_layouts import (
    WORLD_UP,
    Pair,
    associate,
    find_pairs,
    map_pose,
    named_pairs,
    read_pose_matrix,
)
from labeling.records import DatasetRecords, ImageRecord

__all__ = ["associate", "depth_metres", "find_intrinsics_file", "find_pairs", "load_depth", "read_intrinsics",
           "read_rgbd"]

DEPTH_FORMATS = ("auto", "mm", "tum", "sun", "nyu")
_INTRINSICS_NAMES = ("intrinsics.json", "camera_intrinsic.json", "camera_intrinsics.json",
                     "camera-intrinsics.txt")
NO_READING_U16 = 65535


# ---------------------------------------------------------------- intrinsics


def read_intrinsics(path: Path) -> dict:
    """{"fx","fy","cx","cy","distortion"[,"width","height"]} from an intrinsics file in any form
    labeling/formats/intrinsics.py reads (JSON, CameraInfo YAML, a 3x3 matrix as text)."""
    return read_intrinsics_file(path)


def find_intrinsics_file(root: Path, pairs: list[Pair]) -> Path | None:
    """The intrinsics file a dataset carries: in its root, else in the folder above its first
    sequence folder (3DMatch keeps camera-intrinsics.txt beside seq-01/)."""
    dirs = [root] + sorted({p.color.parent.parent for p in pairs} | {p.color.parent for p in pairs})
    for d in dirs:
        for n in _INTRINSICS_NAMES:
            if (d / n).is_file():
                return d / n
    return None


# ---------------------------------------------------------------- depth decoding


def load_depth(path: Path, depth_format: str, scale: float | None, is_tum: bool
               ) -> tuple[bytes | None, float, int]:
    """(PNG bytes to store, or None to store the file as is; depth scale per metre; the number
    of pixels holding a reading). The file is decoded in full: a truncated PNG fails here."""
    fmt = depth_format
    if fmt == "auto":
        up = path.name.upper()
        fmt = ("sun" if up.startswith("SUN") else "nyu" if up.startswith("NYU")
               else "tum" if (is_tum or up.startswith("TUM")) else "mm")
    a, mode = _decode_depth(path)
    if a.ndim != 2:
        raise ImportFormatError(path, None, f"depth must be one channel, found shape {a.shape} (mode {mode})")
    if a.dtype == np.uint8 or mode in ("L", "P", "1", "RGB", "RGBA"):
        raise ImportFormatError(path, None, f"8-bit depth image (mode {mode}) cannot hold metric depth; "
                                "convert it to a 16-bit PNG in millimetres")
    if a.dtype.kind == "f":
        a = np.nan_to_num(a.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        if a.max(initial=0) > 100:  # floats that big are millimetres, not metres
            mm = a
        else:
            mm = a * 1000.0
        out = np.clip(np.round(mm), 0, NO_READING_U16 - 1).astype(np.uint16)
        return _png16(out), 1000.0, int(np.count_nonzero(out))
    if a.min(initial=0) < 0 or a.max(initial=0) > 65535:
        raise ImportFormatError(path, None, f"depth values {a.min()}..{a.max()} do not fit 16 bits")
    v = a.astype(np.uint32)
    if fmt == "sun":
        mm = (((v >> 3) | (v << 13)) & 0xFFFF).astype(np.uint16)
        return _png16(mm), 1000.0, int(np.count_nonzero(mm))
    if fmt == "nyu":
        raw = ((v >> 8) | (v << 8)) & 0xFFFF if path.suffix.lower() == ".pgm" else v
        valid = raw < 1084
        m = np.where(valid, 351.3 / (1092.5 - np.minimum(raw, 1084).astype(np.float64)), 0.0)
        mm = np.clip(np.round(m * 1000), 0, NO_READING_U16 - 1).astype(np.uint16)
        return _png16(mm), 1000.0, int(np.count_nonzero(mm))
    the_scale = scale if scale is not None else (5000.0 if fmt == "tum" else 1000.0)
    no_reading = v == NO_READING_U16
    n_valid = int(np.count_nonzero(v)) - int(np.count_nonzero(no_reading))
    if no_reading.any():  # 7-Scenes' "no reading": stored as 0, as every other camera does
        return _png16(np.where(no_reading, 0, v).astype(np.uint16)), the_scale, n_valid
    if path.suffix.lower() == ".png" and mode.startswith("I;16") and mode != "I;16B":
        return None, the_scale, n_valid
    return _png16(v.astype(np.uint16)), the_scale, n_valid


def depth_metres(path: Path, depth_format: str = "auto", scale: float | None = None,
                 is_tum: bool = False) -> np.ndarray:
    """A depth file as float metres (NaN = no reading), decoded exactly as an import stores it
    (`hazardnav mount` reads a sequence's frames through this)."""
    from PIL import Image

    data, the_scale, _n = load_depth(path, depth_format, scale, is_tum)
    with Image.open(io.BytesIO(data) if data is not None else path) as im:
        raw = np.array(im).astype(np.float64)
    return np.where(raw > 0, raw / the_scale, np.nan)


def _decode_depth(path: Path) -> tuple[np.ndarray, str]:
    """The whole depth array and its mode, the size checked against the pixel limit first."""
    if path.suffix.lower() == ".npy":
        try:
            a = np.load(path, allow_pickle=False, mmap_mode="r")
            if a.ndim >= 2:
                pixel_limit(int(a.shape[1]), int(a.shape[0]), path)
            return np.array(a), str(a.dtype)
        except (OSError, ValueError) as e:
            raise ImportFormatError(path, None, f"not a readable .npy depth array ({e})") from None
    try:
        with open_lazily(path) as im:
            pixel_limit(im.size[0], im.size[1], path)
            return np.array(im), im.mode
    except ImportFormatError:
        raise
    except Exception as e:  # PIL raises many types for broken files
        raise ImportFormatError(path, None, f"not a readable depth image ({type(e).__name__}: {e})") from None


_REENCODE = (".ppm", ".pgm", ".pnm", ".gif")  # colour files the store does not keep as they are


def _as_png(path: Path) -> bytes:
    """PPM/PGM/GIF colour frames re-encoded as PNG (lossless) so the store can keep them."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            rgb = im.convert("RGB")
    except Exception as e:  # PIL raises many types for broken files
        raise ImportFormatError(path, None, f"not a readable image ({type(e).__name__}: {e})") from None
    buf = io.BytesIO()
    rgb.save(buf, format="PNG")
    return buf.getvalue()


def _png16(a: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(a.astype(np.uint16)).save(buf, format="PNG")
    return buf.getvalue()


# ---------------------------------------------------------------- reader


def read_rgbd(path: Path, images: Path | None = None, *, intrinsics: Path | dict | None = None,
              depth_scale: float | None = None, depth_format: str = "auto", split: str | None = None,
              max_dt: float = 0.02, parts: dict | None = None, world_up: str = "-y",
              progress: Progress = None) -> DatasetRecords:
    """Colour + depth pairs under `path` -> one ImageRecord per pair (no boxes).

    `parts` names the files of a layout that is not auto-detected: {"color": "rgb/{id}.png",
    "depth": "d/{id}.png", "pose": "p/{id}.txt" (optional)}, patterns relative to `path`."""
    root = Path(path)
    if not root.is_dir():
        raise ImportFormatError(root, None, "expected a folder of colour + depth frames")
    if depth_format not in DEPTH_FORMATS:
        raise ImportFormatError("--depth-format", None, f"'{depth_format}' is not one of {DEPTH_FORMATS}")
    if depth_scale is not None and not (depth_scale > 0 and depth_scale < 1e9):
        raise ImportFormatError("--depth-scale", None, f"must be a positive number, got {depth_scale}")
    if world_up not in WORLD_UP:
        raise ImportFormatError("--world-up", None, f"'{world_up}' is not one of {', '.join(WORLD_UP)}")
    the_split = check_split(split) if split else "train"
    if parts and (parts.get("color") or parts.get("depth")):
        if not (parts.get("color") and parts.get("depth")):
            raise ImportFormatError("--color" if not parts.get("color") else "--depth", None,
                                    "name both the colour and the depth pattern")
        pairs = named_pairs(root, parts["color"], parts["depth"], parts.get("pose"))
    else:
        pairs = find_pairs(root, max_dt)
    if not pairs:
        raise ImportFormatError(root, None, "no colour + depth pairs found (need color/ + depth/, "
                                "rgb.txt + depth.txt, rgbd.match, 7-Scenes frame-N.color.png + "
                                "frame-N.depth.png or *_color.* + *_depth.* files; or name them "
                                "with --color/--depth patterns)")
    if intrinsics is None:  # the names Open3D, RealSense tools, 7-Scenes and 3DMatch write
        intrinsics = find_intrinsics_file(root, pairs)
    intr = read_intrinsics(intrinsics) if isinstance(intrinsics, str | Path) else intrinsics
    out = DatasetRecords()
    for i, pair in enumerate(pairs):
        rec = _record(root, pair, intr, depth_format, depth_scale, the_split, world_up, out.warnings)
        out.images.append(rec)
        out.sources += [p for p, used in ((pair.color, rec.data is not None),
                                          (pair.depth, rec.depth_data is not None)) if used]
        report(progress, (i + 1) / len(pairs))
    return out


def _record(root: Path, pair: Pair, intr: dict | None, depth_format: str, depth_scale: float | None,
            split: str, world_up: str, warnings: list[str]) -> ImageRecord:
    """One frame's record: colour, depth (none when it holds no reading), intrinsics, pose."""
    c, z = pair.color, pair.depth
    w, h = image_size(c)
    dw, dh = image_size(z) if z.suffix.lower() != ".npy" else (w, h)
    if (dw, dh) != (w, h):
        raise ImportFormatError(z, None, f"depth is {dw}x{dh} but its colour image {c.name} is {w}x{h}")
    data, scale, n_valid = load_depth(z, depth_format, depth_scale, pair.is_tum)
    if intr is not None and "width" in intr and (intr["width"], intr.get("height")) != (w, h):
        raise ImportFormatError(c, "intrinsics", f"intrinsics are for {intr['width']}x{intr.get('height')} "
                                f"but the image is {w}x{h}")
    has_depth = n_valid > 0
    if not has_depth:
        warnings.append(f"{z}: depth has no valid pixel (all zero / no reading); the image "
                        f"{c.name} is imported without depth")
    meta = None
    pose = None
    if pair.pose is not None:
        m = read_pose_matrix(pair.pose)
        pose = map_pose(m, world_up)
        meta = {"camera_to_world": m, "world_up": world_up}
    cdata = _as_png(c) if c.suffix.lower() in _REENCODE else None
    return ImageRecord(
        name=c.relative_to(root).as_posix(), width=w, height=h, file=None if cdata else c,
        data=cdata, split=split, source="import",
        depth_file=z if has_depth and data is None else None,
        depth_data=data if has_depth else None, depth_scale=scale,
        intrinsics=dict(intr, width=w, height=h) if intr is not None else None,
        capture_time=pair.time, pose=pose, meta=meta)
