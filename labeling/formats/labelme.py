"""labelme JSON (one file per image) <-> records, read as labelme's own labelme2coco reads it.

Reading takes a folder (searched recursively) of labelme JSON files. The image is `imagePath`
relative to the JSON file; when that file is missing but `imageData` (base64) is embedded, the
embedded bytes are used. Shapes become objects as labelme's examples/instance_segmentation/
labelme2coco.py makes them: shapes with the same `label` and `group_id` are ONE object (its box
the union of their extents), a shape with `group_id` null is an object of its own. An object
with a `polygon` or `circle` part has a mask: every part's outline as one polygon ring (a
circle as a 24-gon, a rectangle among polygons as its four corners, as labelme2coco fills
them); an object of rectangles only is a plain box. `rectangle` / `mask` (two corners, any order),
`polygon` and `circle` have an extent; `point`, `line`, `linestrip` mark no object and are
skipped. The labels `__ignore__` and `_background_` are not classes: their shapes are skipped.
When a `labels.txt` is present (labelme2coco's --labels), it is the class list and shapes with a
label not in it are skipped, counted in a warning. The image-level `flags` that are true become
the image's tags (meta "tags"). The split is the first folder named train/val/valid/test on the
path, else train.

Writing produces `<split>/<folders>/<stem>.json` + `<split>/<folders>/<image>` (imagePath
relative, imageData null; `<folders>` those of the stored name, which reading gives back) and
`labels.txt` (the class list, read back when present). Coordinates are written exactly. A box
with a mask is written as one `polygon` shape per ring (rings traced from an RLE-only mask,
exact to half a pixel), several rings sharing a `group_id`; its box is then the rings' extent
when read back. A box without a mask is a `rectangle`.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    all_classes,
    as_number,
    check_box,
    check_split,
    folder_split,
    get_dict,
    get_list,
    get_str,
    image_size,
    load_json,
    occlusion_value,
    read_per_file,
    read_text,
    report,
    split_alias,
    stated_size,
    type_name,
    unique_names,
    walk_files,
    write_image,
)
from labeling.formats.mask_io import export_rings, polygon_mask
from labeling.records import DatasetRecords, ImageRecord

_SKIPPED_SHAPES = {"point", "points", "line", "linestrip"}


IGNORED_LABELS = ("__ignore__", "_background_")  # labelme's own: regions to ignore, not classes
_CIRCLE_SIDES = 24


def read_labelme(path: Path, images: Path | None = None, *, split: str | None = None,
                 progress: Progress = None) -> DatasetRecords:
    root = Path(path)
    forced = check_split(split) if split else None
    if root.is_file():
        files, root = [root], root.parent
    elif root.is_dir():
        files = [p for p in walk_files(root) if p.name.lower().endswith(".json")]
    else:
        raise ImportFormatError(root, None, "no such file or folder")
    if not files:
        raise ImportFormatError(root, None, "no labelme JSON files found")
    classes: list[str] = []
    allowed: set[str] | None = None
    labels = root / "labels.txt"
    if labels.is_file():
        classes = [c.strip() for c in read_text(labels).splitlines()
                   if c.strip() and c.strip() not in IGNORED_LABELS]
        allowed = set(classes)
    unlisted: Counter = Counter()
    out = read_per_file(files, root, classes,
                        lambda rel: forced or folder_split(rel) or "train",
                        lambda f, sp: _read_one(f, images, sp, allowed, unlisted, root), progress)
    if unlisted:
        out.warnings.append(
            f"{labels}: skipped {sum(unlisted.values())} objects whose label is not in it, as "
            f"labelme2coco does: " + ", ".join(f"{k} ({n})" for k, n in unlisted.most_common()))
    return out


def _image_file(f: Path, doc: dict, images: Path | None) -> tuple[str, Path | None, bytes | None]:
    """(imagePath as written, the image file or None, embedded imageData bytes or None)."""
    ipath = get_str(doc, "imagePath", f, "imagePath")
    rel = ipath.replace("\\", "/")
    dirs = [f.parent] + ([Path(images)] if images is not None else [])
    file = None
    if not rel.startswith("/") and ".." not in rel.split("/"):
        file = next((d / rel for d in dirs if (d / rel).is_file()), None)
    if file is None:
        # '../images/a.jpg' (labelme writes such paths) or an absolute path: never followed;
        # the file name is looked up beside the JSON, in ../images/ and in --images
        leaf = rel.rsplit("/", 1)[-1]
        if leaf not in ("", ".", ".."):
            for d in dirs + [f.parent.parent / "images", f.parent.parent]:
                if (d / leaf).is_file():
                    file = d / leaf
                    break
    data = None
    if file is None:
        emb = doc.get("imageData")
        if not emb:
            raise ImportFormatError(f, "imagePath", f"image file '{ipath}' not found and no imageData")
        if not isinstance(emb, str):
            raise ImportFormatError(f, "imageData", f"expected base64 text, got {type_name(emb)}")
        try:
            data = base64.b64decode(emb, validate=True)
        except (binascii.Error, ValueError):
            raise ImportFormatError(f, "imageData", "not valid base64") from None
    return rel, file, data


def _name(f: Path, rel: str, root: Path | None) -> str:
    """The image's name: the JSON's folder under the dataset root (less a leading split
    folder, which the export adds) and the image's file name, so "cam 1/a.png" comes back."""
    leaf = rel.rsplit("/", 1)[-1]
    if root is None or not f.is_relative_to(root):
        return leaf
    parts = list(f.parent.relative_to(root).parts)
    if parts and split_alias(parts[0]):
        parts = parts[1:]
    return "/".join([*parts, leaf])


def _read_one(f: Path, images: Path | None, split: str, allowed: set[str] | None = None,
              unlisted: Counter | None = None, root: Path | None = None) -> ImageRecord:
    doc = get_dict(load_json(f), f, "(top level)")
    rel, file, data = _image_file(f, doc, images)
    if "imageWidth" in doc or "imageHeight" in doc:
        w, h = stated_size(doc.get("imageWidth"), doc.get("imageHeight"), f, "imageWidth", "imageHeight")
    else:
        w, h = image_size(file, data, label=f)
    if data is not None:
        image_size(None, data, label=f"{f} (imageData)")  # must be a real image
    rec = ImageRecord(name=_name(f, rel, root), width=w, height=h, file=file, data=data, split=split)
    tags = _flag_tags(doc.get("flags"), f)
    if tags:
        rec.meta = {"tags": tags}
    # shapes sharing (label, group_id) are one object, as labelme2coco groups them
    groups: dict[tuple, list[tuple[str, list[tuple[float, float]], dict, bool]]] = {}
    for k, s in enumerate(get_list(doc, "shapes", f, "shapes")):
        fld = f"shapes[{k}]"
        shape = _read_shape(s, f, fld)
        if shape is None:
            continue
        label, outline, extra, filled = shape
        if label in IGNORED_LABELS:
            continue
        if allowed is not None and label not in allowed:
            if unlisted is not None:
                unlisted[label] += 1
            continue
        gid = s.get("group_id")
        if gid is not None and (isinstance(gid, bool) or not isinstance(gid, int | str)):
            raise ImportFormatError(f, f"{fld}.group_id", f"expected an integer or null, got {type_name(gid)}")
        groups.setdefault((label, ("group", gid) if gid is not None else ("shape", k)), []).append(
            (fld, outline, extra, filled))
    for (label, _gid), parts in groups.items():
        xs = [p[0] for _, outline, _, _ in parts for p in outline]
        ys = [p[1] for _, outline, _, _ in parts for p in outline]
        extra = next((e for _, _, e, _ in parts if e), {})
        fld = parts[0][0] if len(parts) == 1 else f"{parts[0][0]} (group of {len(parts)})"
        box = check_box(f, f"{fld}.points", label, min(xs), min(ys), max(xs), max(ys), w, h, **extra)
        if any(filled for *_, filled in parts):
            box.mask = polygon_mask([[c for p in outline for c in p] for _, outline, _, _ in parts],
                                    w, h, f, f"{fld}.points")
        rec.boxes.append(box)
    return rec


def _flag_tags(flags: object, f: Path) -> list[str]:
    """labelme's image `flags` ({name: true/false}) -> the names that are set, as image tags."""
    if flags is None:
        return []
    if not isinstance(flags, dict):
        raise ImportFormatError(f, "flags", f"expected an object, got {type_name(flags)}")
    return [str(k) for k, v in flags.items() if v is True]


def _read_shape(shape: object, f: Path, fld: str
                ) -> tuple[str, list[tuple[float, float]], dict, bool] | None:
    """(label, outline polygon in pixels, box extras, whether it outlines a mask: polygon or
    circle) of one shape; None for shapes that mark no object (point, line, linestrip)."""
    s = get_dict(shape, f, fld)
    label = get_str(s, "label", f, f"{fld}.label").strip()
    kind = s.get("shape_type") or "polygon"
    if not isinstance(kind, str):
        raise ImportFormatError(f, f"{fld}.shape_type", f"expected a string, got {type_name(kind)}")
    if kind in _SKIPPED_SHAPES:
        return None
    pts = get_list(s, "points", f, f"{fld}.points")
    xy = []
    for j, p in enumerate(pts):
        if not isinstance(p, list) or len(p) != 2:
            raise ImportFormatError(f, f"{fld}.points[{j}]", "expected [x, y]")
        xy.append((as_number(p[0], f, f"{fld}.points[{j}][0]"),
                   as_number(p[1], f, f"{fld}.points[{j}][1]")))
    if kind in ("rectangle", "mask", "circle") and len(xy) != 2:
        raise ImportFormatError(f, f"{fld}.points", f"a {kind} needs 2 points, got {len(xy)}")
    if kind not in ("rectangle", "mask", "circle", "polygon"):
        raise ImportFormatError(f, f"{fld}.shape_type", f"unknown shape type '{kind}'")
    if kind == "polygon" and len(xy) < 3:
        raise ImportFormatError(f, f"{fld}.points", f"a polygon needs >= 3 points, got {len(xy)}")
    if kind == "circle":
        (cx, cy), (ex, ey) = xy
        r = math.hypot(ex - cx, ey - cy)  # inf, not OverflowError, for huge points
        if not math.isfinite(r):
            raise ImportFormatError(f, f"{fld}.points", "circle radius is not a finite number")
        # a polygon for the masks; its extremes (0, 90, 180, 270 deg) are exactly the circle's box
        outline = [(cx + r * math.cos(2 * math.pi * i / _CIRCLE_SIDES),
                    cy + r * math.sin(2 * math.pi * i / _CIRCLE_SIDES)) for i in range(_CIRCLE_SIDES)]
    elif kind in ("rectangle", "mask"):
        (x1, y1), (x2, y2) = xy
        x1, x2 = sorted((x1, x2))
        y1, y2 = sorted((y1, y2))
        outline = [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
    else:
        outline = xy
    extra: dict[str, Any] = {}
    hz = s.get("hazardnav")
    if isinstance(hz, dict):
        if hz.get("occlusion") is not None:
            extra["occlusion"] = occlusion_value(hz["occlusion"], f, f"{fld}.hazardnav.occlusion")
        if hz.get("score") is not None:
            extra["score"] = as_number(hz["score"], f, f"{fld}.hazardnav.score")
    return label, outline, extra, kind in ("polygon", "circle")


def write_labelme(records: DatasetRecords, out_dir: Path, progress: Progress = None) -> None:
    out_dir = Path(out_dir)
    names = unique_names(records.images, flat=False, per_split=True, by_stem=True)
    for k, (im, name) in enumerate(zip(records.images, names, strict=True)):
        folder, _sep, name = name.rpartition("/")  # a name's folders are kept: <split>/<folders>/
        d = out_dir / im.split / folder
        write_image(im, d / name)
        shapes = []
        group = 0
        for b in im.boxes:
            rings = export_rings(b, im.width, im.height)
            hz: dict[str, Any] = {}
            if b.occlusion != "unknown":
                hz["occlusion"] = b.occlusion
            if b.score is not None:
                hz["score"] = b.score
            parts: list[dict[str, Any]]
            if rings:
                gid = None
                if len(rings) > 1:
                    group += 1
                    gid = group
                parts = [{"label": b.class_name,
                          "points": [[r[i], r[i + 1]] for i in range(0, len(r), 2)],
                          "group_id": gid, "description": "", "shape_type": "polygon",
                          "flags": {}} for r in rings]
            else:
                parts = [{"label": b.class_name, "points": [[b.x1, b.y1], [b.x2, b.y2]],
                          "group_id": None, "description": "", "shape_type": "rectangle",
                          "flags": {}}]
            if hz:
                parts[0]["hazardnav"] = hz
            shapes.extend(parts)
        flags = {str(t): True for t in (im.meta or {}).get("tags", [])}
        doc = {"version": "5.4.1", "flags": flags, "shapes": shapes, "imagePath": name,
               "imageData": None, "imageHeight": im.height, "imageWidth": im.width}
        (d / name).with_suffix(".json").write_text(json.dumps(doc, indent=1))
        if k % 200 == 0:
            report(progress, k / max(1, len(records.images)))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "labels.txt").write_text("".join(f"{c}\n" for c in all_classes(records)))
    report(progress, 1.0)
