"""labelme JSON (one file per image) <-> records.

Reading takes a folder (searched recursively) of labelme JSON files. The image is `imagePath`
relative to the JSON file; when that file is missing but `imageData` (base64) is embedded, the
embedded bytes are used. Shapes become boxes: `rectangle` / `mask` (two corners, any order),
`polygon` and `circle` (their bounding box). `point`, `line`, `linestrip` shapes are not boxes
and are skipped. The split is the first folder named train/val/valid/test on the path, else train.

Writing produces `<split>/<stem>.json` + `<split>/<image>` (imagePath relative, imageData null)
and `labels.txt` (the class list, read back when present). Coordinates are written exactly.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from pathlib import Path

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    all_classes,
    as_number,
    as_size,
    check_box,
    check_split,
    folder_split,
    get_dict,
    get_list,
    get_str,
    image_size,
    load_json,
    read_per_file,
    read_text,
    report,
    type_name,
    unique_names,
    walk_files,
    write_image,
)
from labeling.records import OCCLUSION_LEVELS, DatasetRecords, ImageRecord

_SKIPPED_SHAPES = {"point", "points", "line", "linestrip"}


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
    labels = root / "labels.txt"
    if labels.is_file():
        classes = [c.strip() for c in read_text(labels).splitlines()
                   if c.strip() and not c.strip().startswith("__") and c.strip() != "_background_"]
    return read_per_file(files, root, classes,
                         lambda rel: forced or folder_split(rel) or "train",
                         lambda f, sp: _read_one(f, images, sp), progress)


def _read_one(f: Path, images: Path | None, split: str) -> ImageRecord:
    doc = get_dict(load_json(f), f, "(top level)")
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
    if "imageWidth" in doc or "imageHeight" in doc:
        w = as_size(doc.get("imageWidth"), f, "imageWidth")
        h = as_size(doc.get("imageHeight"), f, "imageHeight")
    else:
        w, h = image_size(file, data, label=f)
    if data is not None:
        image_size(None, data, label=f"{f} (imageData)")  # must be a real image
    rec = ImageRecord(name=Path(rel).name, width=w, height=h, file=file, data=data, split=split)
    for k, s in enumerate(get_list(doc, "shapes", f, "shapes")):
        fld = f"shapes[{k}]"
        get_dict(s, f, fld)
        label = get_str(s, "label", f, f"{fld}.label").strip()
        kind = s.get("shape_type") or "polygon"
        if not isinstance(kind, str):
            raise ImportFormatError(f, f"{fld}.shape_type", f"expected a string, got {type_name(kind)}")
        if kind in _SKIPPED_SHAPES:
            continue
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
            x1, y1, x2, y2 = cx - r, cy - r, cx + r, cy + r
        else:
            xs, ys = [p[0] for p in xy], [p[1] for p in xy]
            x1, y1, x2, y2 = min(xs), min(ys), max(xs), max(ys)
        extra = {}
        hz = s.get("hazardnav")
        if isinstance(hz, dict):
            if hz.get("occlusion") in OCCLUSION_LEVELS:
                extra["occlusion"] = hz["occlusion"]
            if hz.get("score") is not None:
                extra["score"] = as_number(hz["score"], f, f"{fld}.hazardnav.score")
        rec.boxes.append(check_box(f, f"{fld}.points", label, x1, y1, x2, y2, w, h, **extra))
    return rec


def write_labelme(records: DatasetRecords, out_dir: Path, progress: Progress = None) -> None:
    out_dir = Path(out_dir)
    names = unique_names(records.images, flat=True, per_split=True, by_stem=True)
    for k, (im, name) in enumerate(zip(records.images, names, strict=True)):
        d = out_dir / im.split
        write_image(im, d / name)
        shapes = []
        for b in im.boxes:
            s = {"label": b.class_name, "points": [[b.x1, b.y1], [b.x2, b.y2]], "group_id": None,
                 "description": "", "shape_type": "rectangle", "flags": {}}
            hz = {}
            if b.occlusion != "unknown":
                hz["occlusion"] = b.occlusion
            if b.score is not None:
                hz["score"] = b.score
            if hz:
                s["hazardnav"] = hz
            shapes.append(s)
        doc = {"version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": name,
               "imageData": None, "imageHeight": im.height, "imageWidth": im.width}
        (d / name).with_suffix(".json").write_text(json.dumps(doc, indent=1))
        if k % 200 == 0:
            report(progress, k / max(1, len(records.images)))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "labels.txt").write_text("".join(f"{c}\n" for c in all_classes(records)))
    report(progress, 1.0)
