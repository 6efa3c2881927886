"""CVAT "for images" XML (1.1) <-> records: a bonus format CVAT users export and import.

Reading takes the XML file, or a folder holding one or more (`annotations.xml`, `<subset>.xml`).
Classes come from `<meta>...<labels>`; `<box>` becomes a box (a `rotation` gives its
axis-aligned bounding box), `<polygon>` its bounding box and its outline as the box's mask;
polygons sharing a label and a non-zero `group_id` on one image are ONE instance (a mask of
several rings, its box their extent), as CVAT groups the parts of an object. `<points>`,
`<polyline>` and shapes without a label are skipped. The split is the image's `subset`
attribute (Train/Validation/Test), else the file name (`train.xml`), else train. Images are
looked up in `images/<subset>/`, `images/`, or beside. The occlusion is the shape's
`<attribute name="occlusion">` when it names one of our levels (the export writes it), else
`occluded="1"` becomes "high" and "0" "low".

Writing produces `annotations.xml` (version 1.1, `<meta><task>` with every class in `<labels>`,
each with the `occlusion` attribute declared) and `images/<Subset>/<name>` (Train, Validation,
Test, CVAT's own project layout). A box without a mask is a `<box>`; a box with a mask is one
`<polygon>` per ring (rings traced from an RLE-only mask, exact to half a pixel), several rings
sharing a `group_id`; its box is then the rings' extent when read back. Coordinates are written
with 4 decimals. `occluded` is "1" for medium and high occlusion, "0" otherwise.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    all_classes,
    check_box,
    check_split,
    find_image,
    fmt_num,
    occlusion_value,
    parse_number,
    report,
    split_alias,
    stated_size,
    unique_names,
    write_image,
)
from labeling.formats.mask_io import export_rings, polygon_mask
from labeling.formats.voc import parse_xml
from labeling.records import OCCLUSION_LEVELS, BoxRecord, DatasetRecords, ImageRecord

_SUBSETS = {"train": "Train", "val": "Validation", "test": "Test"}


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
            rec.boxes = _read_shapes(im, f, fld, w, h)
            for box in rec.boxes:
                if box.class_name not in out.classes:
                    out.classes.append(box.class_name)
            out.images.append(rec)
        report(progress, (k + 1) / len(files))
    return out


def _read_shapes(im: ET.Element, f: Path, fld: str, w: int, h: int) -> list[BoxRecord]:
    """The image's boxes, in the order their first shape appears; polygons sharing
    (label, group_id) joined into one instance."""
    # key -> (field, label, occlusion, box xyxy or None, polygon rings)
    parts: dict[tuple, tuple[str, str, str, tuple[float, ...] | None, list[list[float]]]] = {}
    for j, sh in enumerate(list(im)):
        sfld = f"{fld}.{sh.tag}[{j}]"
        label = (sh.get("label") or "").strip()
        if sh.tag not in ("box", "polygon") or not label:
            continue
        occ = _occlusion(sh, f, sfld)
        if sh.tag == "box":
            x1, y1, x2, y2 = (parse_number(sh.get(a), f, f"{sfld}.{a}")
                              for a in ("xtl", "ytl", "xbr", "ybr"))
            rot = parse_number(sh.get("rotation", "0"), f, f"{sfld}.rotation")
            if rot:
                cx, cy, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) / 2, (y2 - y1) / 2
                c, s = abs(math.cos(math.radians(rot))), abs(math.sin(math.radians(rot)))
                ex, ey = hw * c + hh * s, hw * s + hh * c
                x1, y1, x2, y2 = cx - ex, cy - ey, cx + ex, cy + ey
            parts[("shape", j)] = (sfld, label, occ, (x1, y1, x2, y2), [])
            continue
        ring = _points(sh.get("points") or "", f, f"{sfld}.points")
        gid = (sh.get("group_id") or "").strip()
        key = ("group", label, gid) if gid not in ("", "0") else ("shape", j)
        if key in parts:
            parts[key][4].append(ring)
        else:
            parts[key] = (sfld, label, occ, None, [ring])
    boxes = []
    for sfld, label, occ, xyxy, rings in parts.values():
        mask = None
        if rings:
            where = sfld if len(rings) == 1 else f"{sfld} (group of {len(rings)})"
            xs = [v for r in rings for v in r[0::2]]
            ys = [v for r in rings for v in r[1::2]]
            xyxy = (min(xs), min(ys), max(xs), max(ys))
            mask = polygon_mask(rings, w, h, f, f"{where}.points")
            sfld = where
        assert xyxy is not None
        x1, y1, x2, y2 = xyxy
        box = check_box(f, sfld, label, x1, y1, x2, y2, w, h, occlusion=occ)
        box.mask = mask
        boxes.append(box)
    return boxes


def _points(text: str, f: Path, field: str) -> list[float]:
    """CVAT's 'x,y;x,y;...' as a flat ring."""
    ring: list[float] = []
    for p in text.split(";"):
        xy = p.split(",")
        if len(xy) != 2:
            raise ImportFormatError(f, field, f"expected 'x,y;x,y;...', got {p[:30]!r}")
        ring += [parse_number(xy[0], f, field), parse_number(xy[1], f, field)]
    if len(ring) < 6:
        raise ImportFormatError(f, field, "a polygon needs >= 3 points")
    return ring


def _occlusion(sh: ET.Element, f: Path, field: str) -> str:
    """Our level from `<attribute name="occlusion">` when it names one (a CVAT project's own
    attribute of that name with other values is left alone), else from `occluded`."""
    for a in sh.findall("attribute"):
        if a.get("name") == "occlusion" and (a.text or "").strip().lower() in OCCLUSION_LEVELS:
            return (a.text or "").strip().lower()
    occ = sh.get("occluded")
    return "unknown" if occ is None else occlusion_value(occ, f, f"{field}.occluded",
                                                         {"1": "high", "0": "low"})


def write_cvat(records: DatasetRecords, out_dir: Path, progress: Progress = None) -> None:
    """annotations.xml (CVAT for images 1.1) + images/<Subset>/<name>."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = unique_names(records.images, flat=False, per_split=True)
    root = ET.Element("annotations")
    ET.SubElement(root, "version").text = "1.1"
    task = ET.SubElement(ET.SubElement(root, "meta"), "task")
    for tag, text in (("id", "0"), ("name", "hazardnav export"),
                      ("size", str(len(records.images))), ("mode", "annotation"),
                      ("overlap", "0")):
        ET.SubElement(task, tag).text = text
    labels = ET.SubElement(task, "labels")
    for c in all_classes(records):
        lab = ET.SubElement(labels, "label")
        ET.SubElement(lab, "name").text = c
        ET.SubElement(lab, "type").text = "any"
        attr = ET.SubElement(ET.SubElement(lab, "attributes"), "attribute")
        for tag, text in (("name", "occlusion"), ("mutable", "False"), ("input_type", "select"),
                          ("default_value", "unknown"), ("values", "\n".join(OCCLUSION_LEVELS))):
            ET.SubElement(attr, tag).text = text
    used = [s for s in _SUBSETS if any(im.split == s for im in records.images)]
    ET.SubElement(task, "subsets").text = "\n".join(_SUBSETS[s] for s in used)
    group = 0
    for k, (im, name) in enumerate(zip(records.images, names, strict=True)):
        subset = _SUBSETS.get(im.split, "Train")
        write_image(im, out_dir / "images" / subset / name)
        el = ET.SubElement(root, "image", {"id": str(k), "name": name, "subset": subset,
                                           "width": str(im.width), "height": str(im.height)})
        for b in im.boxes:
            common = {"label": b.class_name, "source": "manual",
                      "occluded": "1" if b.occlusion in ("medium", "high") else "0",
                      "z_order": "0"}
            rings = export_rings(b, im.width, im.height)
            shapes = []
            if rings:
                gid = {}
                if len(rings) > 1:
                    group += 1
                    gid = {"group_id": str(group)}
                for r in rings:
                    pts = ";".join(f"{fmt_num(r[i], 4)},{fmt_num(r[i + 1], 4)}"
                                   for i in range(0, len(r), 2))
                    shapes.append(ET.SubElement(el, "polygon", {**common, "points": pts, **gid}))
            else:
                shapes.append(ET.SubElement(el, "box", {
                    **common, "xtl": fmt_num(b.x1, 4), "ytl": fmt_num(b.y1, 4),
                    "xbr": fmt_num(b.x2, 4), "ybr": fmt_num(b.y2, 4)}))
            for sh in shapes:
                ET.SubElement(sh, "attribute", {"name": "occlusion"}).text = b.occlusion
        if k % 200 == 0:
            report(progress, k / max(1, len(records.images)))
    ET.indent(root, "  ")
    ET.ElementTree(root).write(out_dir / "annotations.xml", encoding="utf-8", xml_declaration=True)
    report(progress, 1.0)
