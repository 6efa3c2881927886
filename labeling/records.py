"""Plain records that importers produce and exporters consume.

Formats (COCO, YOLO, VOC, labelme, RGB-D folders) only translate files to and from these
records; the store alone turns them into rows. That keeps every import one transaction in one
place (`Store.import_records`) and keeps SQL out of the format modules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

OCCLUSION_LEVELS = ("low", "medium", "high", "unknown")
SPLITS = ("train", "val", "test")


@dataclass
class BoxRecord:
    """One box in pixel coordinates (x1 < x2, y1 < y2, inside the image)."""

    class_name: str
    x1: float
    y1: float
    x2: float
    y2: float
    occlusion: str = "unknown"
    score: float | None = None
    source: str = "human"
    # the instance mask, in labeling/masks.py's stored shape ({"polygons": [[x0, y0, ...], ...]}
    # and/or {"rle": {"size": [h, w], "counts": ...}}), when the format has one (COCO
    # segmentation, labelme polygons and a group_id's parts, CVAT/VOC polygons, YOLO-seg)
    mask: dict[str, Any] | None = None


@dataclass
class ImageRecord:
    """One image to import: from a file on disk (`file`) or from bytes (`data`, e.g. a zip entry).

    `name` is the image's original file name, kept so exports can write it back.
    Depth, when present, is a 16-bit PNG (file or bytes) whose values divided by
    `depth_scale` give metres (1000 = millimetres, TUM uses 5000).
    """

    name: str
    width: int
    height: int
    file: Path | None = None
    data: bytes | None = None
    boxes: list[BoxRecord] = field(default_factory=list)
    split: str = "train"
    source: str = "import"
    depth_file: Path | None = None
    depth_data: bytes | None = None
    depth_scale: float = 1000.0
    intrinsics: dict | None = None  # {"fx","fy","cx","cy","width","height","distortion":[...]}
    capture_time: float | None = None
    pose: tuple[float, float, float] | None = None  # (x, y, yaw) in the map frame
    stixels: list[int | None] | None = None  # obstacle row per 20-px stripe, None = free
    meta: dict | None = None  # stored as the image's meta: what a format has no field for
    # (camera_mount, labelme flags as "tags", a 7-Scenes pose as "camera_to_world")


@dataclass
class DatasetRecords:
    """A whole dataset in memory: the classes it names and its images with their boxes."""

    classes: list[str] = field(default_factory=list)
    images: list[ImageRecord] = field(default_factory=list)
    # one line each, naming the file: what the reader left out or changed and the user should
    # know (a depth frame with no valid pixel, a class no box uses...); the CLI prints them
    warnings: list[str] = field(default_factory=list)
    # files whose bytes the records carry as `data` / `depth_data` (re-encoded on the way in):
    # checked like `file` / `depth_file` (a symbolic link out of the dataset is refused)
    sources: list[Path] = field(default_factory=list)
    # what keeps the files of an extracted archive alive as long as the records (formats/)
    _workdir: Any = field(default=None, repr=False, compare=False)
