"""Instance masks on the way in and out of the annotation formats: what every reader and writer
shares, so COCO, labelme, CVAT, VOC and YOLO-seg read masks into labeling/masks.py's one stored
shape with the same checks and the same error wording (ImportFormatError naming the file and
the field), and write them back as polygons or RLE.

A reader's mask is checked against the image (polygons clipped to it, an RLE of the image's
size whose runs cover exactly its pixels: a truncated or garbled counts string is refused, not
decoded into noise); a box read from a format that gives the box keeps it, one that gives only
an outline gets the outline's extent. Writers that only hold polygons get the mask's own rings,
or rings traced from its RLE (labeling.masks.polygons_of: exact to half a pixel).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from labeling.errors import ImportFormatError, ValidationError
from labeling.formats.common import check_box
from labeling.masks import Mask, check_mask, from_bitmap, mask_bbox, polygons_of, to_bitmap
from labeling.records import BoxRecord


def read_mask(mask: Any, width: int, height: int, file: Path | str, field: str) -> Mask:
    """A format's mask ({"polygons": ...} and/or {"rle": ...}) checked against its image;
    every problem an ImportFormatError naming `file` and `field`."""
    if isinstance(mask, dict) and isinstance(mask.get("rle"), dict):
        rle = mask["rle"]
        counts = rle.get("counts")
        if isinstance(counts, list):
            if not all(type(v) is int and v >= 0 for v in counts):
                raise ImportFormatError(file, field, "RLE counts must be non-negative integers")
            if sum(counts) != width * height:
                raise ImportFormatError(file, field, f"RLE counts cover {sum(counts)} pixels, "
                                        f"not the {width}x{height} image's {width * height}")
    try:
        out = check_mask(mask, width, height, "mask")
    except ValidationError as e:
        msg = str(e)
        raise ImportFormatError(file, field, msg[6:] if msg.startswith("mask: ") else msg) from None
    except (TypeError, ValueError) as e:
        raise ImportFormatError(file, field, f"not a mask: {e}") from None
    assert out is not None
    if "rle" in out:
        _check_runs(out, width, height, file, field)
    return out


def _check_runs(mask: Mask, width: int, height: int, file: Path | str, field: str) -> None:
    """A compressed RLE must decode to exactly the image's pixels: pycocotools decodes a short
    counts string into uninitialised memory, so the string is decoded and encoded again (its
    canonical form) and must come back the same."""
    try:
        again = from_bitmap(to_bitmap(mask, height, width))
    except (ValueError, TypeError) as e:
        raise ImportFormatError(file, field, f"RLE counts are not valid: {e}") from None
    if again["rle"]["counts"] != mask["rle"]["counts"]:
        raise ImportFormatError(file, field, f"RLE counts do not cover the {width}x{height} "
                                "image's pixels exactly (truncated or not COCO's encoding)")


def polygon_mask(rings: list[list[float]], width: int, height: int, file: Path | str,
                 field: str) -> Mask:
    """read_mask of {"polygons": rings}."""
    return read_mask({"polygons": rings}, width, height, file, field)


def box_of_mask(file: Path, field: str, cls: str, mask: Mask, width: int, height: int,
                **extra: Any) -> BoxRecord:
    """A BoxRecord whose box is the (checked) mask's extent, carrying the mask."""
    x1, y1, x2, y2 = mask_bbox(mask, height, width)
    box = check_box(file, field, cls, x1, y1, x2, y2, width, height, **extra)
    box.mask = mask
    return box


def export_rings(box: BoxRecord, width: int, height: int) -> list[list[float]]:
    """The box's mask as polygon rings for a polygons-only format (its own rings, or traced
    from its RLE); [] when it has no mask (or the traced RLE has no area)."""
    if box.mask is None:
        return []
    return polygons_of(box.mask, height, width)


def single_ring(rings: list[list[float]]) -> list[float]:
    """Several rings as one, for formats with one polygon per object (YOLO-seg): each further
    ring is joined to the first by a zero-width cut from its nearest vertex and back, as
    Ultralytics' own COCO converter (merge_multi_segment) does, so the filled area is the same."""
    if len(rings) == 1:
        return list(rings[0])
    pts = [np.asarray(r, float).reshape(-1, 2) for r in rings]
    out = pts[0]
    for p in pts[1:]:
        d = ((out[:, None, :] - p[None, :, :]) ** 2).sum(-1)
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        p = np.roll(p, -int(j), axis=0)
        out = np.concatenate([out[:i + 1], p, p[:1], out[i:]])
    return [float(v) for v in out.reshape(-1)]
