"""Where the colour, depth and pose files of an RGB-D dataset are: its layout, found or named.

Auto-detected in every folder under the dataset root (the first that fits a folder wins):
1. TUM RGB-D: `rgb.txt` + `depth.txt` ("timestamp path" lines). Each colour frame is paired with
   the depth frame nearest in time, within `max_dt`, each depth used once (as TUM's associate.py).
2. Open3D: `rgbd.match` ("depth/x.png color/x.jpg" lines).
3. A `color/` (or `rgb/`, `image/`, `images/`, `colour/`) + `depth/` folder pair, matched by
   file stem; when no stem matches and both hold as many files, paired in sorted order.
4. Microsoft 7-Scenes (and 3DMatch, which shares it): `frame-NNNNNN.color.png|jpg` +
   `frame-NNNNNN.depth.png` in one folder (`seq-XX/`), with `frame-NNNNNN.pose.txt` (a 4x4
   camera-to-world matrix) when present.
5. Flat pairs in one folder: `<key>_color.*` / `<key>_rgb.*` with `<key>_depth.*` (also with
   `-` or `.` before the kind), and `<key>_pose.txt` when present.
Any other layout is named by hand (`parts`, the CLI's --color/--depth/--pose): a path pattern
relative to the root with one `{id}` placeholder, e.g. `cam/{id}.jpg`, `range/{id}.png`,
`poses/{id}.txt`: every file the colour pattern matches is a frame, its depth and pose the
files the other patterns name for the same id.
"""

from __future__ import annotations

import bisect
import glob
import os
import re
from dataclasses import dataclass
from pathlib import Path

from labeling.errors import ImportFormatError
from labeling.formats.common import is_image_name, read_text

_COLOR_DIRS = ("color", "rgb", "image", "images", "colour")
_DEPTH_EXTS = (".png", ".pgm", ".tif", ".tiff", ".npy")
_FLAT = re.compile(r"^(?P<key>.+?)[._-](?P<kind>color|colour|rgb|depth)\.(?P<ext>[A-Za-z0-9]+)$",
                   re.IGNORECASE)
_POSE_SUFFIXES = (".pose.txt", "_pose.txt", "-pose.txt")


@dataclass
class Pair:
    """One frame's files: colour, depth, its capture time and pose file when the layout has them."""

    color: Path
    depth: Path
    time: float | None = None
    is_tum: bool = False  # TUM's lists: depth in 1/5000 m unless told otherwise
    pose: Path | None = None  # a 4x4 camera-to-world matrix as text
    layout: str = ""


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


def find_pairs(root: Path, max_dt: float = 0.02) -> list[Pair]:
    """Every frame of every auto-detected layout under root (see the module docstring)."""
    out: list[Pair] = []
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
                out.append(Pair(_safe_join(d, c, d / "rgb.txt", c), _safe_join(d, z, d / "depth.txt", z),
                                t, True, layout="tum"))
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
                out.append(Pair(cp, zp, layout="open3d"))
                skip |= {cp.parent, zp.parent}
            continue
        cdir = next((d / n for n in _COLOR_DIRS if n in dirnames), None)
        if cdir is not None and "depth" in dirnames:
            out += _pair_folders(cdir, d / "depth")
            skip |= {cdir, d / "depth"}
            continue
        out += _flat_pairs(d, filenames)
    return out


def _flat_pairs(d: Path, filenames: list[str]) -> list[Pair]:
    """7-Scenes `frame-N.color.png` + `frame-N.depth.png` (+ `frame-N.pose.txt`), or
    `<key>_color.*` + `<key>_depth.*` (+ `<key>_pose.txt`), in one folder."""
    flat: dict[str, dict[str, Path]] = {}
    for fn in sorted(filenames):
        m = _FLAT.match(fn)
        if m:
            kind = "depth" if m.group("kind").lower() == "depth" else "color"
            flat.setdefault(m.group("key"), {}).setdefault(kind, d / fn)
    names = set(filenames)
    out = []
    for key in sorted(flat):
        if set(flat[key]) != {"color", "depth"}:
            continue
        pose = next((d / (key + s) for s in _POSE_SUFFIXES if key + s in names), None)
        seven = ".color." in flat[key]["color"].name
        out.append(Pair(flat[key]["color"], flat[key]["depth"], pose=pose,
                        layout="7-scenes" if seven else "flat"))
    return out


def _pair_folders(cdir: Path, ddir: Path) -> list[Pair]:
    colors = sorted(p for p in cdir.iterdir() if p.is_file() and is_image_name(p))
    depths = sorted(p for p in ddir.iterdir() if p.is_file() and p.suffix.lower() in _DEPTH_EXTS)
    by_stem = {p.stem: p for p in depths}
    pairs = [Pair(c, by_stem[c.stem], layout="folders") for c in colors if c.stem in by_stem]
    if not pairs and colors and len(colors) == len(depths):
        return [Pair(c, z, layout="folders") for c, z in zip(colors, depths, strict=True)]
    unmatched = [c.name for c in colors if c.stem not in by_stem]
    if unmatched:
        raise ImportFormatError(cdir / unmatched[0], None,
                                f"no depth file with the same name in {ddir} ({len(unmatched)} colour files unmatched)")
    return pairs


def named_pairs(root: Path, color: str, depth: str, pose: str | None = None) -> list[Pair]:
    """Frames of a layout named by hand: patterns relative to root with one `{id}` each."""
    pats = {"--color": color, "--depth": depth, **({"--pose": pose} if pose else {})}
    for opt, pat in pats.items():
        rel = pat.replace("\\", "/")
        if pat.count("{id}") != 1:
            raise ImportFormatError(opt, None, f"pattern '{pat}' needs exactly one {{id}}, e.g. rgb/{{id}}.png")
        if rel.startswith("/") or ".." in rel.split("/"):
            raise ImportFormatError(opt, None, f"pattern '{pat}' must be relative to the dataset folder")
    head, tail = color.split("{id}")
    rx = re.compile("^" + re.escape(head) + r"(?P<id>.+?)" + re.escape(tail) + "$")
    found = sorted(glob.glob(glob.escape(str(root)) + "/" + head.replace("\\", "/") + "*" + tail))
    out = []
    for f in found:
        m = rx.match(Path(f).relative_to(root).as_posix())
        if m is None or not Path(f).is_file():
            continue
        key = m.group("id")
        z = root / depth.replace("{id}", key)
        if not z.is_file():
            raise ImportFormatError(f, None, f"no depth file {z.relative_to(root)} for it (--depth '{depth}')")
        p = root / pose.replace("{id}", key) if pose else None
        if p is not None and not p.is_file():
            raise ImportFormatError(f, None, f"no pose file {p.relative_to(root)} for it (--pose '{pose}')")
        out.append(Pair(Path(f), z, pose=p, layout="named"))
    if not out:
        raise ImportFormatError(root, "--color", f"no file matches '{color}'")
    return out


# ---------------------------------------------------------------- poses

# The map frame (x, y on the floor, z up) from a pose file's world frame, by which world axis
# is up. 7-Scenes and 3DMatch poses come from KinectFusion, whose world is the first camera's
# optical frame: y points down, so up is "-y" (the default); a motion-capture world is "z".
WORLD_UP = {
    "-y": ((0, 0, 1), (-1, 0, 0), (0, -1, 0)),
    "y": ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    "z": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-z": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "x": ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
    "-x": ((0, 1, 0), (0, 0, -1), (-1, 0, 0)),
}


def read_pose_matrix(path: Path) -> list[list[float]]:
    """A 4x4 camera-to-world matrix written as text (16 numbers, 4 rows), last row 0 0 0 1."""
    import math

    vals = []
    for tok in read_text(path).replace(",", " ").split():
        try:
            vals.append(float(tok))
        except ValueError:
            raise ImportFormatError(path, None, f"pose: {tok[:20]!r} is not a number") from None
    if len(vals) != 16:
        raise ImportFormatError(path, None, f"pose must be a 4x4 matrix (16 numbers), got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ImportFormatError(path, None, "pose holds a number that is not finite")
    m = [vals[i:i + 4] for i in range(0, 16, 4)]
    if any(abs(a - b) > 1e-6 for a, b in zip(m[3], (0.0, 0.0, 0.0, 1.0), strict=True)):
        raise ImportFormatError(path, None, "pose: the last row must be 0 0 0 1")
    return m


def map_pose(camera_to_world: list[list[float]], world_up: str = "-y") -> tuple[float, float, float]:
    """The robot pose (x, y, yaw) in the map frame of a camera-to-world matrix (optical camera
    frame): the camera's position on the floor plane and the heading of its optical axis."""
    import math

    r = WORLD_UP[world_up]
    t = [camera_to_world[i][3] for i in range(3)]
    fwd = [camera_to_world[i][2] for i in range(3)]  # the optical z axis in the world
    x, y = (sum(r[k][i] * t[i] for i in range(3)) for k in (0, 1))
    fx, fy = (sum(r[k][i] * fwd[i] for i in range(3)) for k in (0, 1))
    return float(x), float(y), float(math.atan2(fy, fx))
