"""RGB-D frames (colour + depth pairs) -> records (images without boxes, with depth).

A folder is searched (recursively) for any of these layouts; every one found is imported:
1. TUM RGB-D: `rgb.txt` + `depth.txt` ("timestamp path" lines). Each colour frame is paired with
   the depth frame nearest in time, within `max_dt` (0.02 s), each depth used once (as TUM's
   associate.py). Depth scale 5000 per metre unless `depth_scale` says otherwise.
2. Open3D: `rgbd.match` ("depth/x.png color/x.jpg" lines).
3. A `color/` (or `rgb/`, `image/`) + `depth/` folder pair, matched by file stem; when no stem
   matches at all and both hold the same number of files, they are paired in sorted order.
4. Flat pairs in one folder: `<key>_color.*` / `<key>_rgb.*` with `<key>_depth.*`.

Depth is stored as a 16-bit PNG whose values / `depth_scale` are metres. Encodings found in the
wild are handled per file (`depth_format="auto"`):
- 16-bit PNG / PGM in millimetres (default scale 1000) or TUM (5000): kept as is;
- SUN RGB-D (files named SUN_*): bit-rotated millimetres d = (v >> 3) | (v << 13), decoded;
- NYU Depth v2 raw (files named NYU_*): byte-swapped Kinect disparity, converted with
  NYU's toolbox formula 351.3 / (1092.5 - raw) metres (raw >= 1084 = no reading);
- 32-bit float (TIFF / .npy): metres, converted to millimetres;
- 8-bit depth is refused: it cannot hold metric depth (error names the file and its mode).
Intrinsics come from a JSON file (`intrinsics` argument, else `intrinsics.json` /
`camera_intrinsic.json` in the folder): Open3D/RealSense `intrinsic_matrix` (column-major 3x3, with
width/height), `{"fx","fy","cx","cy"}` (or RealSense `ppx`/`ppy`), or `K` (row-major).
"""

from __future__ import annotations

import bisect
import io
import os
import re
from pathlib import Path

import numpy as np

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    as_number,
    check_split,
    get_dict,
    image_size,
    is_image_name,
    load_json,
    read_text,
    report,
)
from labeling.records import DatasetRecords, ImageRecord

DEPTH_FORMATS = ("auto", "mm", "tum", "sun", "nyu")
_COLOR_DIRS = ("color", "rgb", "image", "images", "colour")
_INTRINSICS_NAMES = ("intrinsics.json", "camera_intrinsic.json", "camera_intrinsics.json")
_DEPTH_EXTS = (".png", ".pgm", ".tif", ".tiff", ".npy")


# ---------------------------------------------------------------- intrinsics


def read_intrinsics(path: Path) -> dict:
    """{"fx","fy","cx","cy","width","height","distortion"} from an intrinsics JSON file."""
    path = Path(path)
    doc = get_dict(load_json(path), path, "(top level)")
    if isinstance(doc.get("intrinsic"), dict):  # Open3D PinholeCameraParameters
        doc = doc["intrinsic"]
    out: dict = {}
    if "intrinsic_matrix" in doc:
        m = doc["intrinsic_matrix"]
        if not isinstance(m, list) or len(m) != 9:
            raise ImportFormatError(path, "intrinsic_matrix", "expected 9 numbers (column-major 3x3)")
        m = [as_number(v, path, f"intrinsic_matrix[{i}]") for i, v in enumerate(m)]
        out = {"fx": m[0], "fy": m[4], "cx": m[6], "cy": m[7]}
    elif "K" in doc or "k" in doc:
        k = doc.get("K", doc.get("k"))
        if isinstance(k, list) and len(k) == 3 and all(isinstance(r, list) and len(r) == 3 for r in k):
            k = [v for r in k for v in r]
        if not isinstance(k, list) or len(k) != 9:
            raise ImportFormatError(path, "K", "expected a 3x3 matrix (row-major)")
        k = [as_number(v, path, f"K[{i}]") for i, v in enumerate(k)]
        out = {"fx": k[0], "fy": k[4], "cx": k[2], "cy": k[5]}
    else:
        for key, alts in (("fx", ("fx",)), ("fy", ("fy",)), ("cx", ("cx", "ppx")), ("cy", ("cy", "ppy"))):
            name = next((a for a in alts if a in doc), None)
            if name is None:
                raise ImportFormatError(path, key, "missing (need intrinsic_matrix, K or fx/fy/cx/cy)")
            out[key] = as_number(doc[name], path, name)
    for key in ("width", "height"):
        if key in doc:
            v = as_number(doc[key], path, key)
            if v <= 0 or v != int(v):
                raise ImportFormatError(path, key, f"expected a positive integer, got {doc[key]!r}")
            out[key] = int(v)
    for key in ("fx", "fy"):
        if out[key] <= 0:
            raise ImportFormatError(path, key, f"focal length must be > 0, got {out[key]:g}")
    dist = doc.get("distortion", doc.get("coeffs", doc.get("D")))
    if dist is not None:
        if not isinstance(dist, list):
            raise ImportFormatError(path, "distortion", "expected a list of numbers")
        out["distortion"] = [as_number(v, path, f"distortion[{i}]") for i, v in enumerate(dist)]
    else:
        out["distortion"] = []
    return out


# ---------------------------------------------------------------- pairing


def _read_list(path: Path) -> list[tuple[float, str]]:
    out = []
    for n, line in enumerate(read_text(path).splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 2:
            raise ImportFormatError(path, f"line {n}", "expected 'timestamp filename'")
        try:
            t = float(tok[0])
        except ValueError:
            raise ImportFormatError(path, f"line {n}", f"timestamp {tok[0][:30]!r} is not a number") from None
        if t != t or t in (float("inf"), float("-inf")):
            raise ImportFormatError(path, f"line {n}", "timestamp must be finite")
        out.append((t, tok[1]))
    return out


def associate(rgb: list[tuple[float, str]], depth: list[tuple[float, str]], max_dt: float
              ) -> list[tuple[float, str, str]]:
    """Nearest-timestamp pairs within max_dt, each frame used once (smallest gaps first)."""
    depth = sorted(depth)
    times = [t for t, _ in depth]
    cands = []
    for t, f in rgb:
        i = bisect.bisect_left(times, t)
        for j in (i - 1, i, i + 1):
            if 0 <= j < len(times) and abs(times[j] - t) <= max_dt:
                cands.append((abs(times[j] - t), t, f, j))
    cands.sort()
    used_r, used_d, pairs = set(), set(), []
    for _dt, t, f, j in cands:
        if (t, f) in used_r or j in used_d:
            continue
        used_r.add((t, f))
        used_d.add(j)
        pairs.append((t, f, depth[j][1]))
    pairs.sort()
    return pairs


def _safe_join(root: Path, rel: str, file: Path, field: str) -> Path:
    rel = rel.replace("\\", "/")
    if rel.startswith("/") or ".." in rel.split("/"):
        raise ImportFormatError(file, field, f"path '{rel}' escapes the dataset folder")
    p = root / rel
    if not p.is_file():
        raise ImportFormatError(file, field, f"file '{rel}' not found")
    return p


def find_pairs(root: Path, max_dt: float = 0.02) -> list[tuple[Path, Path, float | None, bool]]:
    """(colour, depth, capture time, is_tum) for every layout found under root."""
    out: list[tuple[Path, Path, float | None, bool]] = []
    skip: set[Path] = set()
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        dirnames.sort()
        if d in skip:
            dirnames[:] = []
            continue
        names = set(filenames)
        if "rgb.txt" in names and "depth.txt" in names:
            rgb, dep = _read_list(d / "rgb.txt"), _read_list(d / "depth.txt")
            pairs = associate(rgb, dep, max_dt)
            if rgb and not pairs:
                raise ImportFormatError(d / "rgb.txt", None,
                                        f"no colour frame has a depth frame within {max_dt} s")
            for t, c, z in pairs:
                out.append((_safe_join(d, c, d / "rgb.txt", c), _safe_join(d, z, d / "depth.txt", z), t, True))
            skip |= {(d / c).parent for _, c, _ in pairs} | {(d / z).parent for _, _, z in pairs}
            continue
        if "rgbd.match" in names:
            f = d / "rgbd.match"
            for n, line in enumerate(read_text(f).splitlines(), 1):
                tok = line.split()
                if not tok:
                    continue
                if len(tok) != 2:
                    raise ImportFormatError(f, f"line {n}", "expected 'depth_path color_path'")
                z, c = tok
                cp, zp = _safe_join(d, c, f, f"line {n}"), _safe_join(d, z, f, f"line {n}")
                out.append((cp, zp, None, False))
                skip |= {cp.parent, zp.parent}
            continue
        cdir = next((d / n for n in _COLOR_DIRS if n in dirnames), None)
        if cdir is not None and "depth" in dirnames:
            out += _pair_folders(cdir, d / "depth")
            skip |= {cdir, d / "depth"}
            continue
        flat: dict[str, dict[str, Path]] = {}
        for fn in sorted(filenames):
            m = re.match(r"^(.*?)[_-](color|colour|rgb|depth)\.[A-Za-z0-9]+$", fn, re.IGNORECASE)
            if m:
                kind = "depth" if m.group(2).lower() == "depth" else "color"
                flat.setdefault(m.group(1), {})[kind] = d / fn
        for key in sorted(flat):
            if set(flat[key]) == {"color", "depth"}:
                out.append((flat[key]["color"], flat[key]["depth"], None, False))
    return out


def _pair_folders(cdir: Path, ddir: Path) -> list[tuple[Path, Path, float | None, bool]]:
    colors = sorted(p for p in cdir.iterdir() if p.is_file() and is_image_name(p))
    depths = sorted(p for p in ddir.iterdir() if p.is_file() and p.suffix.lower() in _DEPTH_EXTS)
    by_stem = {p.stem: p for p in depths}
    pairs = [(c, by_stem[c.stem], None, False) for c in colors if c.stem in by_stem]
    if not pairs and colors and len(colors) == len(depths):
        return [(c, z, None, False) for c, z in zip(colors, depths, strict=True)]
    unmatched = [c.name for c in colors if c.stem not in by_stem]
    if unmatched:
        raise ImportFormatError(cdir / unmatched[0], None,
                                f"no depth file with the same name in {ddir} ({len(unmatched)} colour files unmatched)")
    return pairs


# ---------------------------------------------------------------- depth decoding


def load_depth(path: Path, depth_format: str, scale: float | None, is_tum: bool
               ) -> tuple[bytes | None, float]:
    """(PNG bytes to store, or None to store the file as is; depth scale per metre)."""
    from PIL import Image

    fmt = depth_format
    if fmt == "auto":
        up = path.name.upper()
        fmt = ("sun" if up.startswith("SUN") else "nyu" if up.startswith("NYU")
               else "tum" if (is_tum or up.startswith("TUM")) else "mm")
    if path.suffix.lower() == ".npy":
        try:
            a = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ImportFormatError(path, None, f"not a readable .npy depth array ({e})") from None
        mode = str(a.dtype)
    else:
        try:
            with Image.open(path) as im:
                mode = im.mode
                a = np.array(im)
        except Exception as e:  # PIL raises many types for broken files
            raise ImportFormatError(path, None, f"not a readable depth image ({type(e).__name__}: {e})") from None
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
        return _png16(np.clip(np.round(mm), 0, 65535).astype(np.uint16)), 1000.0
    if a.min(initial=0) < 0 or a.max(initial=0) > 65535:
        raise ImportFormatError(path, None, f"depth values {a.min()}..{a.max()} do not fit 16 bits")
    v = a.astype(np.uint32)
    if fmt == "sun":
        mm = ((v >> 3) | (v << 13)) & 0xFFFF
        return _png16(mm.astype(np.uint16)), 1000.0
    if fmt == "nyu":
        raw = ((v >> 8) | (v << 8)) & 0xFFFF if path.suffix.lower() == ".pgm" else v
        valid = raw < 1084
        m = np.where(valid, 351.3 / (1092.5 - np.minimum(raw, 1084).astype(np.float64)), 0.0)
        return _png16(np.clip(np.round(m * 1000), 0, 65535).astype(np.uint16)), 1000.0
    the_scale = scale if scale is not None else (5000.0 if fmt == "tum" else 1000.0)
    if path.suffix.lower() == ".png" and mode.startswith("I;16") and mode != "I;16B":
        return None, the_scale
    return _png16(v.astype(np.uint16)), the_scale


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
              max_dt: float = 0.02, progress: Progress = None) -> DatasetRecords:
    """Colour + depth pairs under `path` -> one ImageRecord per pair (no boxes)."""
    root = Path(path)
    if not root.is_dir():
        raise ImportFormatError(root, None, "expected a folder of colour + depth frames")
    if depth_format not in DEPTH_FORMATS:
        raise ImportFormatError("--depth-format", None, f"'{depth_format}' is not one of {DEPTH_FORMATS}")
    if depth_scale is not None and not (depth_scale > 0 and depth_scale < 1e9):
        raise ImportFormatError("--depth-scale", None, f"must be a positive number, got {depth_scale}")
    the_split = check_split(split) if split else "train"
    if intrinsics is None:  # the names Open3D's reconstruction system and RealSense tools write
        intrinsics = next((root / n for n in _INTRINSICS_NAMES if (root / n).is_file()), None)
    intr = read_intrinsics(intrinsics) if isinstance(intrinsics, str | Path) else intrinsics
    pairs = find_pairs(root, max_dt)
    if not pairs:
        raise ImportFormatError(root, None, "no colour + depth pairs found (need color/ + depth/, "
                                "rgb.txt + depth.txt, rgbd.match or *_color.* + *_depth.* files)")
    out = DatasetRecords()
    for i, (c, z, t, is_tum) in enumerate(pairs):
        w, h = image_size(c)
        dw, dh = image_size(z) if z.suffix.lower() != ".npy" else (w, h)
        if (dw, dh) != (w, h):
            raise ImportFormatError(z, None, f"depth is {dw}x{dh} but its colour image {c.name} is {w}x{h}")
        data, scale = load_depth(z, depth_format, depth_scale, is_tum)
        if intr is not None and "width" in intr and (intr["width"], intr.get("height")) != (w, h):
            raise ImportFormatError(c, "intrinsics", f"intrinsics are for {intr['width']}x{intr.get('height')} "
                                    f"but the image is {w}x{h}")
        rel = c.relative_to(root).as_posix()
        cdata = _as_png(c) if c.suffix.lower() in _REENCODE else None
        out.images.append(ImageRecord(
            name=rel, width=w, height=h, file=None if cdata else c, data=cdata,
            split=the_split, source="import",
            depth_file=z if data is None else None, depth_data=data, depth_scale=scale,
            intrinsics=dict(intr, width=w, height=h) if intr is not None else None,
            capture_time=t))
        report(progress, (i + 1) / len(pairs))
    return out
