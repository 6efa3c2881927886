"""Pascal VOC XML <-> records.

Reading takes a folder with `Annotations/*.xml` (+ `JPEGImages/`, optional `ImageSets/Main/
<split>.txt` naming each split) or, as Roboflow exports it, the XML files beside the images,
possibly in `train/`, `valid/`, `test/` sub-folders (that folder names the split). The image is
found by `<filename>` in JPEGImages/, beside the XML, or in --images. Size comes from `<size>`
when it is there, else from the image header.

A stored name's folders are kept: an image named "cam 1/a.png" is written to
`JPEGImages/cam 1/a.png` with `Annotations/cam 1/a.xml` (`<folder>` JPEGImages/cam 1,
`<filename>` a.png) and "cam 1/a" in ImageSets, and read back under that name.

Coordinates are taken as written (no 1-based shift: VOC's own devkit data, Roboflow, CVAT and
Datumaro all write them so that `xmax - xmin` is the box width in pixels). VOC files in the wild
carry fractional values, so we read floats and write up to 4 decimals (round-trip tolerance
1e-4 px). The writer produces `Annotations/`, `JPEGImages/`, `ImageSets/Main/<split>.txt` and a
`labels.txt` with the class list, which the reader uses when present so unused classes survive.

Masks: an object's `<polygon>` (Roboflow's VOC export: `<x1>..<xN>`, `<y1>..<yN>` children) is
its mask, the `<bndbox>` staying its box; several `<polygon>` elements are several rings of one
mask. The writer writes a box's mask as one `<polygon>` per ring (6 decimals; rings traced
from an RLE-only mask, exact to half a pixel).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Literal, overload
from xml.sax.saxutils import escape

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    all_classes,
    check_box,
    check_split,
    find_image,
    fmt_num,
    folder_split,
    image_size,
    occlusion_value,
    parse_number,
    read_per_file,
    read_text,
    report,
    stated_size,
    unique_names,
    walk_files,
    write_image,
)
from labeling.formats.mask_io import export_rings, polygon_mask
from labeling.records import SPLITS, DatasetRecords, ImageRecord

_OCC_FROM_VOC = {"0": "low", "1": "high"}
_POLY_TAG = re.compile(r"^([xy])(\d+)$")


def _polygon_ring(el: ET.Element, path: Path, field: str) -> list[float]:
    """A Roboflow `<polygon>`: `<x1>`, `<y1>`, `<x2>`, ... in index order."""
    xs: dict[int, float] = {}
    ys: dict[int, float] = {}
    for c in el:
        m = _POLY_TAG.match(c.tag)
        if m is None:
            raise ImportFormatError(path, field, f"unexpected <{c.tag}> (expected <x1>, <y1>, ...)")
        (xs if m.group(1) == "x" else ys)[int(m.group(2))] = parse_number(
            (c.text or "").strip(), path, f"{field}.{c.tag}")
    if sorted(xs) != sorted(ys):
        raise ImportFormatError(path, field, "every <xN> needs its <yN> and the other way round")
    return [v for k in sorted(xs) for v in (xs[k], ys[k])]


def _polygon_xml(ring: list[float]) -> str:
    pts = "".join(f"      <x{k + 1}>{fmt_num(ring[2 * k], 6)}</x{k + 1}>\n"
                  f"      <y{k + 1}>{fmt_num(ring[2 * k + 1], 6)}</y{k + 1}>\n"
                  for k in range(len(ring) // 2))
    return f"    <polygon>\n{pts}    </polygon>\n"


def parse_xml(path: Path) -> ET.Element:
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise ImportFormatError(path, None, f"cannot read file: {e.strerror or e}") from None
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise ImportFormatError(path, None, "XML with DOCTYPE/ENTITY declarations is refused")
    try:
        return ET.fromstring(data)
    except ET.ParseError as e:
        line, col = e.position
        raise ImportFormatError(path, None, f"invalid XML at line {line} column {col}: {e.msg if hasattr(e, 'msg') else e}") from None


@overload
def _text(el: ET.Element, tag: str, path: Path, field: str,
          required: Literal[True] = True) -> str: ...
@overload
def _text(el: ET.Element, tag: str, path: Path, field: str, required: bool) -> str | None: ...
def _text(el: ET.Element, tag: str, path: Path, field: str, required: bool = True) -> str | None:
    """The stripped text of el's child `tag`; missing: ImportFormatError, or None."""
    child = el.find(tag)
    if child is None or child.text is None or not child.text.strip():
        if required:
            raise ImportFormatError(path, field, "missing")
        return None
    return child.text.strip()


def read_voc(path: Path, images: Path | None = None, *, split: str | None = None,
             progress: Progress = None) -> DatasetRecords:
    """Parse a VOC dataset folder (classic or Roboflow layout) into records."""
    root = Path(path)
    if not root.is_dir():
        raise ImportFormatError(root, None, "expected a VOC dataset folder (Annotations/*.xml)")
    forced = check_split(split) if split else None
    if (root / "Annotations").is_dir():
        xmls = sorted((root / "Annotations").rglob("*.xml"))
    else:
        xmls = [p for p in walk_files(root) if p.name.lower().endswith(".xml")]
    if not xmls:
        raise ImportFormatError(root, None, "no VOC annotation files (*.xml) found")

    split_of: dict[str, str] = {}
    main = root / "ImageSets" / "Main"
    for s in SPLITS:
        f = main / f"{s}.txt"
        if f.is_file():
            for line in read_text(f).splitlines():
                key = line.strip()  # an id per line, which may hold spaces ("frame 001")
                if key:
                    split_of.setdefault(key, s)

    classes: list[str] = []
    labels = root / "labels.txt"
    if labels.is_file():
        classes = [ln.strip() for ln in read_text(labels).splitlines() if ln.strip()]

    ann = root / "Annotations"

    def split_for(rel: Path) -> str:
        """ImageSets/Main names an XML by its path under Annotations/ without .xml."""
        xml = root / rel
        key = xml.relative_to(ann).with_suffix("").as_posix() if xml.is_relative_to(ann) else rel.stem
        return forced or split_of.get(key) or split_of.get(rel.stem) or folder_split(rel) or "train"

    return read_per_file(xmls, root, classes, split_for,
                         lambda x, sp: _read_one(x, root, images, sp), progress)


def _read_one(x: Path, root: Path, images: Path | None, split: str) -> ImageRecord:
    doc = parse_xml(x)
    if doc.tag != "annotation":
        raise ImportFormatError(x, None, f"root element is <{doc.tag}>, expected <annotation>")
    fname = _text(doc, "filename", x, "annotation.filename", required=False)
    if fname is None:
        fname = x.stem + ".jpg"
    rel = fname.replace("\\", "/")
    if rel.startswith("/") or ".." in rel.split("/"):
        raise ImportFormatError(x, "annotation.filename", f"'{fname}' escapes the dataset folder")
    ann = root / "Annotations"
    sub = x.parent.relative_to(ann) if x.is_relative_to(ann) else Path()  # Annotations/<sub>/a.xml
    dirs = ([Path(images)] if images is not None else []) + [root / "JPEGImages" / sub, root / "JPEGImages",
                                                               x.parent, root]
    file = find_image([d / rel for d in dirs] + [d / Path(rel).name for d in dirs])
    if file is None and "." not in Path(rel).name:
        file = find_image([d / (rel + e) for d in dirs for e in (".jpg", ".png", ".jpeg")])
    if file is None:
        raise ImportFormatError(x, "annotation.filename", f"image file '{fname}' not found "
                                f"(looked in {', '.join(str(d) for d in dirs)})")
    size = doc.find("size")
    w_t = _text(size, "width", x, "annotation.size.width", False) if size is not None else None
    h_t = _text(size, "height", x, "annotation.size.height", False) if size is not None else None
    if w_t is not None and h_t is not None:
        wf = parse_number(w_t, x, "annotation.size.width")
        hf = parse_number(h_t, x, "annotation.size.height")
        if wf == 0 and hf == 0:  # some tools write 0 x 0 when they did not know the size
            w, h = image_size(file)
        else:
            w, h = stated_size(wf, hf, x, "annotation.size.width", "annotation.size.height")
    else:
        w, h = image_size(file)
    rec = ImageRecord(name=(sub / Path(rel).name).as_posix(), width=w, height=h, file=file, split=split)
    for k, obj in enumerate(doc.findall("object")):
        fld = f"object[{k}]"
        name = _text(obj, "name", x, f"{fld}.name")
        bb = obj.find("bndbox")
        if bb is None:
            raise ImportFormatError(x, f"{fld}.bndbox", "missing")
        x1, y1, x2, y2 = (parse_number(_text(bb, t, x, f"{fld}.bndbox.{t}"), x,
                                       f"{fld}.bndbox.{t}")
                          for t in ("xmin", "ymin", "xmax", "ymax"))
        occ = _text(obj, "occluded", x, f"{fld}.occluded", required=False)
        extra = {"occlusion": occlusion_value(occ, x, f"{fld}.occluded", _OCC_FROM_VOC)} if occ else {}
        hz = _text(obj, "hazardnav_occlusion", x, "", required=False)
        if hz is not None:
            extra["occlusion"] = occlusion_value(hz, x, f"{fld}.hazardnav_occlusion")
        box = check_box(x, f"{fld}.bndbox", name, x1, y1, x2, y2, w, h, **extra)
        polys = obj.findall("polygon")
        if polys:
            field = f"{fld}.polygon"
            box.mask = polygon_mask([_polygon_ring(el, x, field) for el in polys], w, h, x, field)
        rec.boxes.append(box)
    return rec


def write_voc(records: DatasetRecords, out_dir: Path, progress: Progress = None) -> None:
    """Annotations/*.xml + JPEGImages/ + ImageSets/Main/<split>.txt + labels.txt."""
    out_dir = Path(out_dir)
    names = unique_names(records.images, flat=False, per_split=False, by_stem=True)
    (out_dir / "Annotations").mkdir(parents=True, exist_ok=True)
    (out_dir / "ImageSets" / "Main").mkdir(parents=True, exist_ok=True)
    per_split: dict[str, list[str]] = {s: [] for s in SPLITS}
    for k, (im, name) in enumerate(zip(records.images, names, strict=True)):
        write_image(im, out_dir / "JPEGImages" / name)
        stem = name.rpartition(".")[0]  # "cam 1/frame 001": a name's folders are kept
        per_split[im.split].append(stem)
        folder, _sep, leaf = name.rpartition("/")
        objs = []
        for b in im.boxes:
            occ = {"low": "0", "high": "1", "medium": "1"}.get(b.occlusion)
            objs.append(
                "  <object>\n"
                f"    <name>{escape(b.class_name)}</name>\n"
                "    <pose>Unspecified</pose>\n    <truncated>0</truncated>\n"
                "    <difficult>0</difficult>\n"
                + (f"    <occluded>{occ}</occluded>\n" if occ else "")
                + (f"    <hazardnav_occlusion>{b.occlusion}</hazardnav_occlusion>\n"
                   if b.occlusion != "unknown" else "")
                + "    <bndbox>\n"
                f"      <xmin>{fmt_num(b.x1, 4)}</xmin>\n      <ymin>{fmt_num(b.y1, 4)}</ymin>\n"
                f"      <xmax>{fmt_num(b.x2, 4)}</xmax>\n      <ymax>{fmt_num(b.y2, 4)}</ymax>\n"
                "    </bndbox>\n"
                + "".join(_polygon_xml(r) for r in export_rings(b, im.width, im.height))
                + "  </object>\n")
        xml = (f"<annotation>\n  <folder>{escape('/'.join(['JPEGImages'] + ([folder] if folder else [])))}</folder>\n"
               f"  <filename>{escape(leaf)}</filename>\n"
               f"  <size>\n    <width>{im.width}</width>\n    <height>{im.height}</height>\n"
               "    <depth>3</depth>\n  </size>\n  <segmented>0</segmented>\n"
               + "".join(objs) + "</annotation>\n")
        (out_dir / "Annotations" / f"{stem}.xml").parent.mkdir(parents=True, exist_ok=True)
        (out_dir / "Annotations" / f"{stem}.xml").write_text(xml, encoding="utf-8")
        if k % 200 == 0:
            report(progress, k / max(1, len(records.images)))
    for s, stems in per_split.items():
        if stems:
            (out_dir / "ImageSets" / "Main" / f"{s}.txt").write_text("".join(f"{x}\n" for x in stems))
    (out_dir / "labels.txt").write_text("".join(f"{c}\n" for c in all_classes(records)))
    report(progress, 1.0)
