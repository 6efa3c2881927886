"""Instance masks: one shape for every layer, so a mask read from COCO, labelme, CVAT, VOC
polygons or YOLO-seg, drawn in Annotate, predicted by a mask head or rendered by the
simulator is the same value everywhere, and only this module turns it into pixels.

A mask is a small dict, JSON-ready as stored:
- `{"polygons": [[x0, y0, x1, y1, ...], ...]}`: one or more rings in image pixels (floats,
  pixel corners at integers, as COCO draws them), or
- `{"rle": {"size": [height, width], "counts": "..."}}`: COCO's compressed run-length
  encoding, made and read only through pycocotools' mask API (never written by hand),
- or both (polygons as drawn, RLE as rasterised); None means the box has no mask.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from pycocotools import mask as cocomask

from labeling.errors import ValidationError

Mask = dict[str, Any]


def _ring(ring: Any, where: str, i: int) -> list[float]:
    if not isinstance(ring, (list, tuple)):
        raise ValidationError(f"{where}: polygon {i} must be a list of numbers, got {ring!r:.60}")
    try:
        out = [float(v) for v in ring]
    except (TypeError, ValueError):
        raise ValidationError(f"{where}: polygon {i} has a value that is not a number") from None
    if len(out) < 6 or len(out) % 2:
        raise ValidationError(f"{where}: polygon {i} needs at least 3 (x, y) points as an even "
                              f"number of values, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValidationError(f"{where}: polygon {i} has a value that is not finite")
    return out


def check_mask(mask: Any, width: int, height: int, where: str = "mask") -> Mask | None:
    """The mask in its stored form, or a ValidationError naming what is wrong.

    Polygons may reach a little past the image (annotators click on the border); they are
    clipped to it. An RLE must have the image's size: one made for another resolution
    would silently mark the wrong pixels.
    """
    if mask is None:
        return None
    if not isinstance(mask, dict) or not ({"polygons", "rle"} & set(mask)):
        raise ValidationError(f"{where}: expected {{'polygons': [...]}} and/or {{'rle': ...}}, "
                              f"got {mask!r:.80}")
    unknown = set(mask) - {"polygons", "rle"}
    if unknown:
        raise ValidationError(f"{where}: unknown key(s) {sorted(unknown)}")
    out: Mask = {}
    if "polygons" in mask:
        polys = mask["polygons"]
        if not isinstance(polys, (list, tuple)) or not polys:
            raise ValidationError(f"{where}: 'polygons' must be a non-empty list of rings")
        rings = []
        for i, ring in enumerate(polys):
            pts = _ring(ring, where, i)
            xs = [min(max(v, 0.0), float(width)) for v in pts[0::2]]
            ys = [min(max(v, 0.0), float(height)) for v in pts[1::2]]
            rings.append([c for xy in zip(xs, ys, strict=True) for c in xy])
        out["polygons"] = rings
    if "rle" in mask:
        rle = mask["rle"]
        if not isinstance(rle, dict) or "size" not in rle or "counts" not in rle:
            raise ValidationError(f"{where}: 'rle' must hold 'size' and 'counts'")
        size = [int(v) for v in rle["size"]]
        if size != [int(height), int(width)]:
            raise ValidationError(f"{where}: RLE size {size} is not the image's "
                                  f"[{height}, {width}]")
        counts = rle["counts"]
        if isinstance(counts, list):  # uncompressed COCO RLE (iscrowd): compress it
            counts = cocomask.frPyObjects({"size": size, "counts": counts}, *size)["counts"]
        if isinstance(counts, bytes):
            counts = counts.decode("ascii")
        if not isinstance(counts, str):
            raise ValidationError(f"{where}: RLE 'counts' must be a string or a list of runs")
        out["rle"] = {"size": size, "counts": counts}
    return out


def to_bitmap(mask: Mask, height: int, width: int) -> np.ndarray:
    """The mask's pixels as a bool (height, width) array (RLE wins when both are present:
    it is what was rasterised)."""
    if "rle" in mask:
        rle = {"size": mask["rle"]["size"], "counts": mask["rle"]["counts"].encode("ascii")}
        return cocomask.decode(rle).astype(bool)
    rles = cocomask.frPyObjects([list(map(float, r)) for r in mask["polygons"]], height, width)
    return cocomask.decode(cocomask.merge(rles)).astype(bool)


def from_bitmap(bitmap: np.ndarray) -> Mask:
    """An RLE mask of a bool (height, width) array."""
    rle = cocomask.encode(np.asfortranarray(bitmap.astype(np.uint8)))
    return {"rle": {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}}


def polygons_of(mask: Mask, height: int, width: int, tolerance: float = 0.5) -> list[list[float]]:
    """Polygon rings for a mask (its own when it has them; traced from the RLE otherwise), for
    formats that only hold polygons. Tracing follows pixel borders, so a traced ring is exact
    to half a pixel before `tolerance` simplifies it."""
    if "polygons" in mask:
        return [list(r) for r in mask["polygons"]]
    import cv2

    bm = to_bitmap(mask, height, width).astype(np.uint8)
    # trace on a 2x grid so the ring runs along pixel corners, not pixel centres
    big = cv2.resize(bm, (width * 2, height * 2), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(big, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    rings = []
    for c in contours:
        c = cv2.approxPolyDP(c, tolerance * 2, True)
        if len(c) >= 3:
            pts = (c.reshape(-1, 2).astype(np.float64) + 0.5) / 2.0
            rings.append([float(v) for v in pts.reshape(-1)])
    return rings


def mask_bbox(mask: Mask, height: int, width: int) -> tuple[float, float, float, float]:
    """The mask's extent as xyxy pixels: a box with a mask keeps this box unless its source
    says otherwise."""
    if "polygons" in mask:
        xs = [v for r in mask["polygons"] for v in r[0::2]]
        ys = [v for r in mask["polygons"] for v in r[1::2]]
        return min(xs), min(ys), max(xs), max(ys)
    x, y, w, h = (float(v) for v in cocomask.toBbox(
        {"size": mask["rle"]["size"], "counts": mask["rle"]["counts"].encode("ascii")}))
    return x, y, x + w, y + h


def mask_area(mask: Mask, height: int, width: int) -> int:
    """Pixels inside the mask."""
    return int(to_bitmap(mask, height, width).sum())


def polygon_ring(points: Sequence[tuple[float, float]]) -> list[float]:
    """A ring as the flat [x0, y0, x1, y1, ...] list the polygons use."""
    return [float(c) for p in points for c in p]


# ---------------------------------------------------------------- stored form (labeling store)
CLEAR = "clear"
"""`store.boxes.update(box_id, version, mask=CLEAR)` removes a box's mask (mask=None, or no
mask argument, leaves it as it is)."""


try:  # msgspec (installed with viser) writes and reads float lists several times faster
    import msgspec as _msgspec
except ImportError:  # pragma: no cover - json alone gives the same values
    _msgspec = None  # type: ignore[assignment]


def dumps_mask(mask: Mask | None) -> str | None:
    """The JSON text a mask is stored as (`boxes.mask`, `detections.mask`); None for none."""
    if mask is None:
        return None
    if _msgspec is not None:
        return _msgspec.json.encode(mask).decode("utf-8")
    return json.dumps(mask, separators=(",", ":"))


def loads_mask(text: str | None) -> Mask | None:
    """A stored mask column back as the dict (None for NULL)."""
    if not text:
        return None
    out: Mask = _msgspec.json.decode(text) if _msgspec is not None else json.loads(text)
    return out


def checked_fast(mask: Any, width: int, height: int) -> bool:
    """Whether `mask` is already in check_mask's output form (polygons only, float values,
    inside the image), so a bulk import can store it as it is; False means: check it."""
    if type(mask) is not dict or len(mask) != 1:
        return False
    polys = mask.get("polygons")
    if type(polys) is not list or not polys:
        return False
    fw, fh = float(width), float(height)
    for ring in polys:
        if (type(ring) is not list or len(ring) < 6 or len(ring) % 2
                or not all(type(v) is float for v in ring)):
            return False
        xs, ys = ring[0::2], ring[1::2]
        # bounded comparisons are False for NaN, so a NaN anywhere fails one of them
        if not (0.0 <= min(xs) and max(xs) <= fw and 0.0 <= min(ys) and max(ys) <= fh):
            return False
        if not all(0.0 <= v <= fw for v in xs) or not all(0.0 <= v <= fh for v in ys):
            return False
    return True


def mask_box(mask: Mask, width: int, height: int, where: str = "mask"
             ) -> tuple[float, float, float, float]:
    """The box a checked mask gives its box (mask_bbox), or a ValidationError when the mask
    covers no area (an empty RLE, a polygon folded flat)."""
    x1, y1, x2, y2 = mask_bbox(mask, height, width)
    if not (x1 < x2 and y1 < y2):
        raise ValidationError(f"{where}: the mask is empty (its extent is "
                              f"({x1:g}, {y1:g}, {x2:g}, {y2:g}))")
    return float(x1), float(y1), float(x2), float(y2)
