"""CVAT "for images" XML (1.1) -> records (reading only: a bonus format CVAT users export).

Takes the XML file, or a folder holding one or more (`annotations.xml`, `<subset>.xml`). Classes
come from `<meta>...<labels>`; `<box>` becomes a box (a `rotation` gives its axis-aligned
bounding box), `<polygon>` its bounding box and its outline as the box's mask (one polygon per
instance: CVAT's `group_id` is not read); `<points>`, `<polyline>` and shapes without a label
are skipped. The split is the image's `subset` attribute (Train/Validation/Test), else the file
name (`train.xml`), else train. Images are looked up in `images/<subset>/`, `images/`, or beside.
`occluded="1"` becomes occlusion "high", "0" becomes "low".
"""

from __future__ import annotations

import math
from pathlib import Path

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    check_box,
    check_split,
    find_image,
    occlusion_value,
    parse_number,
    report,
    split_alias,
    stated_size,
)
from labeling.formats.mask_io import polygon_mask
from labeling.formats.voc import parse_xml
from labeling.records import DatasetRecords, ImageRecord


def read_cvat(path: Path, images: Path | None = None, *, split: str | None = None,
              progress: Progress = None) -> DatasetRecords:
    path = Path(path)
    files = sorted(path.glob("*.xml")) if path.is_dir() else [path]
    if not files:
        raise ImportFormatError(path, None, "no CVAT XML file found")
    forced = check_split(split) if split else None
    out = DatasetRecords()
    for k, f in enumerate(files):
        doc = parse_xml(f)
        if doc.tag != "annotations":
            raise ImportFormatError(f, None, f"root element is <{doc.tag}>, expected <annotations>")
        for lab in doc.iter("label"):
            n = lab.findtext("name")
            if n and n.strip() and n.strip() not in out.classes:
                out.classes.append(n.strip())
        imgs = doc.findall("image")
        for i, im in enumerate(imgs):
            fld = f"image[{i}]"
            name = im.get("name")
            if not name:
                raise ImportFormatError(f, f"{fld}.name", "missing")
            rel = name.replace("\\", "/")
            if rel.startswith("/") or ".." in rel.split("/"):
                raise ImportFormatError(f, f"{fld}.name", f"'{name}' escapes the dataset folder")
            subset = im.get("subset") or ""
            sp = forced or split_alias(subset) or split_alias(f.stem) or "train"
            roots = ([Path(images)] if images is not None else []) + [f.parent / "images", f.parent]
            dirs = ([r / subset for r in roots] if subset else []) + roots
            file = find_image([d / rel for d in dirs] + [d / Path(rel).name for d in dirs])
            if file is None:
                raise ImportFormatError(f, f"{fld}.name", f"image file '{name}' not found "
                                        f"(looked in {', '.join(str(d) for d in dirs)})")
            w, h = stated_size(parse_number(im.get("width"), f, f"{fld}.width"),
                               parse_number(im.get("height"), f, f"{fld}.height"), f,
                               f"{fld}.width", f"{fld}.height")
            rec = ImageRecord(name=rel, width=w, height=h, file=file, split=sp)
            for j, sh in enumerate(list(im)):
                sfld = f"{fld}.{sh.tag}[{j}]"
                label = (sh.get("label") or "").strip()
                if sh.tag not in ("box", "polygon") or not label:
                    continue
                if sh.tag == "box":
                    x1, y1, x2, y2 = (parse_number(sh.get(a), f, f"{sfld}.{a}")
                                      for a in ("xtl", "ytl", "xbr", "ybr"))
                    rot = parse_number(sh.get("rotation", "0"), f, f"{sfld}.rotation")
                    if rot:
                        cx, cy, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 2, (y2 - y1) / 2
                        c, s = abs(math.cos(math.radians(rot))), abs(math.sin(math.radians(rot)))
                        ex, ey = hw * c + hh * s, hw * s + hh * c
                        x1, y1, x2, y2 = cx - ex, cy - ey, cx + ex, cy + ey
                else:
                    pts = []
                    for p in (sh.get("points") or "").split(";"):
                        xy = p.split(",")
                        if len(xy) != 2:
                            raise ImportFormatError(f, f"{sfld}.points", f"expected 'x,y;x,y;...', got {p[:30]!r}")
                        pts.append((parse_number(xy[0], f, f"{sfld}.points"),
                                    parse_number(xy[1], f, f"{sfld}.points")))
                    if len(pts) < 3:
                        raise ImportFormatError(f, f"{sfld}.points", "a polygon needs >= 3 points")
                    x1, x2 = min(p[0] for p in pts), max(p[0] for p in pts)
                    y1, y2 = min(p[1] for p in pts), max(p[1] for p in pts)
                mask = None
                if sh.tag == "polygon":
                    mask = polygon_mask([[c for p in pts for c in p]], w, h, f, f"{sfld}.points")
                occ = sh.get("occluded")
                occ = "unknown" if occ is None else occlusion_value(occ, f, f"{sfld}.occluded",
                                                                    {"1": "high", "0": "low"})
                box = check_box(f, sfld, label, x1, y1, x2, y2, w, h, occlusion=occ)
                box.mask = mask
                rec.boxes.append(box)
                if label not in out.classes:
                    out.classes.append(label)
            out.images.append(rec)
        report(progress, (k + 1) / len(files))
    return out
