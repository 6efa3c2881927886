"""ROS map_server / map_saver maps (YAML + PGM/PNG) and nav_msgs/OccupancyGrid messages.

The pixel rules are nav2_map_server's `map_io.cpp`, so a map we load reads like ROS reads it and a
map we save reads back in ROS unchanged:

- load: shade = mean of the channels / 255 (alpha averaged in for trinary images with alpha);
  occ = shade if negate else 1 - shade; trinary: occ > occupied_thresh -> 100, occ < free_thresh
  -> 0, else -1; scale: like trinary, but a not-opaque pixel is -1 and values in between are
  rint((occ - free) / (occupied - free) * 100); raw: the pixel value itself if 0..100, else -1.
- save: trinary: unknown -> 205, value <= rint(100 free) -> 254, value >= rint(100 occupied) -> 0,
  else 205; scale: grey (100 - v) / 100 with unknown transparent (PNG); raw: the value, unknown 255.
- the image's first row is the top of the map (highest y); our arrays have row 0 at the lowest y.

A relative `image:` is relative to the YAML's folder; an absolute one that does not exist (maps
copied from another machine) falls back to the file of the same name beside the YAML, and only if
that is missing too we fail, naming both paths.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image

from maps.errors import MapError
from maps.grid import MapMetadata, OccupancyGrid

MODES = ("trinary", "scale", "raw")
_DEFAULTS = {"mode": "trinary", "negate": 0}


def _read_yaml(yaml_path: Path) -> dict[str, Any]:
    if not yaml_path.is_file():
        raise MapError(f"{yaml_path}: map YAML not found")
    try:
        doc = yaml.safe_load(yaml_path.read_text())
    except yaml.YAMLError as e:
        raise MapError(f"{yaml_path}: not valid YAML ({e})") from e
    if not isinstance(doc, dict):
        raise MapError(f"{yaml_path}: expected a mapping of map_server keys, got {type(doc).__name__}")
    for key in ("image", "resolution", "origin", "occupied_thresh", "free_thresh"):
        if key not in doc:
            raise MapError(f"{yaml_path}: field '{key}' is missing")
    return {**_DEFAULTS, **doc}


def resolve_image_path(yaml_path: Path, image: str) -> Path:
    """Where the map image really is (see the module docstring for the fallback rule)."""
    yaml_path = Path(yaml_path)
    named = Path(str(image))
    candidate = named if named.is_absolute() else yaml_path.parent / named
    if candidate.is_file():
        return candidate
    beside = yaml_path.parent / named.name
    if named.is_absolute() and beside.is_file():
        return beside
    tried = f"{candidate}" + (f" (nor {beside})" if named.is_absolute() else "")
    raise MapError(f"{yaml_path}: field 'image': image file {image!r} not found: looked for {tried}")


def _pixel_occupancy(
    img: Image.Image, mode: str, negate: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(occ in [0,1] as map_io computes it, opaque mask, shade) per pixel, image row order."""
    if img.mode in ("I;16", "I;16B", "I"):
        raise MapError(f"{img.filename}: 16-bit images are not supported by map_server")
    if img.mode == "P":
        img = img.convert("RGBA")
    bands = img.getbands()
    arr = np.asarray(img, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[..., None]
    has_alpha = "A" in bands
    colour = arr[..., : arr.shape[-1] - (1 if has_alpha else 0)]
    alpha = arr[..., -1] if has_alpha else np.full(arr.shape[:2], 255.0)
    if colour.shape[-1] == 1 and len(bands) <= 2:
        channels = [colour[..., 0]] * 3  # grey = r = g = b
    else:
        channels = [colour[..., i] for i in range(3)]
    if mode == "trinary" and has_alpha:
        channels = [*channels, alpha]
    shade = np.sum(channels, axis=0) / len(channels) / 255.0
    occ = shade if negate else 1.0 - shade
    return occ, alpha == 255.0, shade


def cells_from_image(img: Image.Image, meta: MapMetadata) -> np.ndarray:
    """map_server's per-pixel rule; returns int8 cells in IMAGE row order (first row = top)."""
    occ, opaque, shade = _pixel_occupancy(img, meta.mode, meta.negate)
    hi, lo = meta.occupied_thresh, meta.free_thresh
    if meta.mode == "raw":
        v = np.round(shade * 255.0)
        return np.where((v >= 0) & (v <= 100), v, -1).astype(np.int8)
    cells = np.full(occ.shape, -1, dtype=np.int8)
    if meta.mode == "trinary":
        cells[occ < lo] = 0
        cells[hi < occ] = 100
        return cells
    # scale
    mid = np.rint((occ - lo) / (hi - lo) * 100.0)
    cells = np.where(hi < occ, 100, np.where(occ < lo, 0, mid))
    cells = np.where(opaque, cells, -1)
    return cells.astype(np.int8)


def _metadata(doc: dict[str, Any], yaml_path: Path, image_path: Path) -> MapMetadata:
    mode = str(doc["mode"]).lower()
    if mode not in MODES:
        raise MapError(f"{yaml_path}: field 'mode': {doc['mode']!r} is not one of {', '.join(MODES)}")
    try:
        occ, free = float(doc["occupied_thresh"]), float(doc["free_thresh"])
    except (TypeError, ValueError) as e:
        raise MapError(f"{yaml_path}: thresholds must be numbers ({e})") from e
    if not 0.0 <= free < occ <= 1.0:
        raise MapError(
            f"{yaml_path}: fields 'free_thresh'/'occupied_thresh': need 0 <= free < occupied <= 1, "
            f"got {free} and {occ}"
        )
    negate = doc["negate"]
    if negate not in (0, 1, True, False):
        raise MapError(f"{yaml_path}: field 'negate': must be 0 or 1, got {negate!r}")
    return MapMetadata(image=image_path, mode=mode, negate=bool(negate), occupied_thresh=occ,
                       free_thresh=free, yaml_path=yaml_path)


def load_map(yaml_path: str | Path) -> OccupancyGrid:
    """Read a map_server map exactly as nav2's map_server would publish it."""
    yaml_path = Path(yaml_path)
    doc = _read_yaml(yaml_path)
    image_path = resolve_image_path(yaml_path, doc["image"])
    meta = _metadata(doc, yaml_path, image_path)
    try:
        resolution = float(doc["resolution"])
        origin = [float(v) for v in doc["origin"]]
    except (TypeError, ValueError) as e:
        raise MapError(f"{yaml_path}: field 'resolution'/'origin' is not numeric ({e})") from e
    if len(origin) != 3:
        raise MapError(f"{yaml_path}: field 'origin': expected [x, y, yaw], got {doc['origin']!r}")
    if not resolution > 0:
        raise MapError(f"{yaml_path}: field 'resolution': must be > 0, got {resolution}")
    try:
        with Image.open(image_path) as img:
            img.load()
            cells = cells_from_image(img, meta)
    except OSError as e:
        raise MapError(f"{image_path}: cannot read map image ({e})") from e
    return OccupancyGrid(np.flipud(cells).copy(), resolution, tuple(origin), meta)  # type: ignore[arg-type]


def image_from_cells(data: np.ndarray, mode: str, free_thresh: float, occupied_thresh: float) -> Image.Image:
    """map_saver's rule; `data` in OUR row order (row 0 = lowest y); returns the image (top first)."""
    d = np.flipud(np.asarray(data)).astype(np.int16)
    unknown = (d < 0) | (d > 100)
    if mode == "trinary":
        free_i, occ_i = int(np.rint(free_thresh * 100)), int(np.rint(occupied_thresh * 100))
        px = np.full(d.shape, 205, np.uint8)
        px[~unknown & (d <= free_i)] = 254
        px[~unknown & (d >= occ_i)] = 0
        return Image.fromarray(px, mode="L")
    if mode == "scale":
        grey = np.rint((100.0 - np.clip(d, 0, 100)) / 100.0 * 255.0)
        grey = np.where(unknown, 128, grey).astype(np.uint8)
        alpha = np.where(unknown, 0, 255).astype(np.uint8)
        return Image.fromarray(np.stack([grey, alpha], axis=-1), mode="LA")
    if mode == "raw":
        return Image.fromarray(np.where(unknown, 255, d).astype(np.uint8), mode="L")
    raise MapError(f"save mode {mode!r} is not one of {', '.join(MODES)}")


def _yaml_number(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else "0.0"


def save_map(
    grid: OccupancyGrid,
    yaml_path: str | Path,
    *,
    mode: str = "trinary",
    image_format: str | None = None,
    free_thresh: float | None = None,
    occupied_thresh: float | None = None,
) -> Path:
    """Write YAML + image the way map_saver does (image beside the YAML, named relatively).

    Thresholds default to the grid's metadata. Scale mode needs transparency for unknown cells,
    so it defaults to PNG; the others to PGM. Returns the YAML path.
    """
    yaml_path = Path(yaml_path)
    mode = mode.lower()
    if mode not in MODES:
        raise MapError(f"save mode {mode!r} is not one of {', '.join(MODES)}")
    fmt = (image_format or ("png" if mode == "scale" else "pgm")).lower()
    if mode == "scale" and fmt == "pgm":
        raise MapError(f"{yaml_path}: scale mode needs transparency for unknown cells; use png")
    free = grid.meta.free_thresh if free_thresh is None else float(free_thresh)
    occ = grid.meta.occupied_thresh if occupied_thresh is None else float(occupied_thresh)
    if not 0.0 <= free < occ <= 1.0:
        raise MapError(f"{yaml_path}: need 0 <= free_thresh < occupied_thresh <= 1, got {free}, {occ}")
    image_path = yaml_path.with_suffix("." + fmt)
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    image_from_cells(grid.data, mode, free, occ).save(image_path)
    ox, oy, yaw = grid.origin
    text = (
        f"image: {image_path.name}\n"
        f"mode: {mode}\n"
        f"resolution: {_yaml_number(grid.resolution)}\n"
        f"origin: [{_yaml_number(ox)}, {_yaml_number(oy)}, {_yaml_number(yaw)}]\n"
        f"negate: 0\n"
        f"occupied_thresh: {_yaml_number(occ)}\n"
        f"free_thresh: {_yaml_number(free)}\n"
    )
    yaml_path.write_text(text)
    return yaml_path


# --- nav_msgs/OccupancyGrid as a plain dict ---------------------------------------------------


def _yaw_to_quaternion(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def _quaternion_to_yaw(q: dict[str, float]) -> float:
    x, y, z, w = (float(q.get(k, 0.0)) for k in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def to_occupancy_grid_msg(grid: OccupancyGrid, frame_id: str = "map", stamp: float = 0.0) -> dict[str, Any]:
    """nav_msgs/OccupancyGrid fields as a dict (data: flat int8 row-major, row 0 = origin side)."""
    ox, oy, yaw = grid.origin
    sec = int(math.floor(stamp))
    return {
        "header": {"stamp": {"sec": sec, "nanosec": int(round((stamp - sec) * 1e9))}, "frame_id": frame_id},
        "info": {
            "map_load_time": {"sec": sec, "nanosec": 0},
            "resolution": float(grid.resolution),
            "width": grid.width,
            "height": grid.height,
            "origin": {"position": {"x": ox, "y": oy, "z": 0.0}, "orientation": _yaw_to_quaternion(yaw)},
        },
        "data": np.ascontiguousarray(grid.data, dtype=np.int8).reshape(-1).copy(),
    }


def from_occupancy_grid_msg(msg: dict[str, Any]) -> OccupancyGrid:
    """The inverse of `to_occupancy_grid_msg`; validates sizes so a bad message fails by name."""
    try:
        info = msg["info"]
        w, h = int(info["width"]), int(info["height"])
        res = float(info["resolution"])
        pos, q = info["origin"]["position"], info["origin"]["orientation"]
    except (KeyError, TypeError) as e:
        raise MapError(f"OccupancyGrid message: field {e} is missing") from e
    data = np.asarray(msg.get("data", []), dtype=np.int8).reshape(-1)
    if data.size != w * h:
        raise MapError(f"OccupancyGrid message: field 'data' has {data.size} cells, info says {w}x{h}")
    return OccupancyGrid(data.reshape(h, w).copy(), res, (float(pos["x"]), float(pos["y"]), _quaternion_to_yaw(q)))
