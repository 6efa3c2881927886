"""COCO detection JSON <-> records.

Reading accepts one annotations JSON, or a folder holding either Datumaro's layout
(`annotations/instances_<split>.json` + `images/<split>/`) or Roboflow's
(`<split>/_annotations.coco.json` with the images beside it). Boxes are COCO `bbox` = [x, y, w, h]
in pixels, turned into xyxy (kept as given, even where it differs from the mask's extent).
`segmentation` becomes the box's mask: a list of polygons as {"polygons": ...}, an RLE (COCO's
compressed `counts` string, or the uncompressed list of runs crowd annotations use) as
{"rle": ...}; `[]` or none is no mask. Crowd annotations (`iscrowd: 1`) keep their bbox and mask
as a normal box (the store has no crowd flag).

Writing produces the Datumaro layout: `annotations/instances_<split>.json` (every category in
every file, so the class list survives) and `images/<split>/<name>`. Coordinates are written as
Python floats (exact), so a round trip is lossless to well below 1e-3 px. A mask with polygons
is written as polygons, one with only an RLE as the compressed RLE (`area` the mask's pixels;
`iscrowd` 0 always): both read back as they were.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

try:
    import msgspec
except ImportError:  # pragma: no cover - installed with viser; json alone still works
    _HAVE_MSGSPEC = False
else:
    _HAVE_MSGSPEC = True

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    BOX_SLOP_PX,
    MAX_IMAGE_SIZE,
    Progress,
    all_classes,
    as_number,
    check_box,
    check_split,
    find_image,
    get_dict,
    get_list,
    get_str,
    image_size,
    load_json,
    occlusion_value,
    read_bytes,
    report,
    split_alias,
    stated_size,
    type_name,
    unique_names,
    write_image,
)
from labeling.formats.mask_io import read_mask
from labeling.limits import max_pixels
from labeling.masks import Mask, mask_area
from labeling.records import SPLITS, BoxRecord, DatasetRecords, ImageRecord


def _split_word(json_path: Path) -> str | None:
    """The subset a JSON file names: instances_val.json -> 'val'; valid/_annotations.coco.json -> 'valid'."""
    m = re.match(r"^(?:instances|annotations|person_keypoints|labels)_(.+)$", json_path.stem)
    if m:
        return m.group(1)
    if json_path.stem.startswith("_annotations"):
        return json_path.parent.name
    return None


def find_coco_files(root: Path) -> list[Path]:
    """The COCO JSON files of a dataset folder (Datumaro, Roboflow or plain)."""
    found = sorted((root / "annotations").glob("*.json")) if (root / "annotations").is_dir() else []
    if not found:
        found = sorted(root.glob("*/_annotations.coco.json")) + sorted(root.glob("_annotations.coco.json"))
    if not found:
        found = sorted(root.glob("*.json"))
    if not found:  # deeper (e.g. a zip holding <name>/train/_annotations.coco.json)
        found = sorted(root.rglob("_annotations.coco.json")) or sorted(root.rglob("instances_*.json"))
    if not found:
        raise ImportFormatError(root, None, "no COCO annotations JSON found (looked for "
                                "annotations/*.json, */_annotations.coco.json, *.json)")
    return found


def read_coco(path: Path, images: Path | None = None, *, split: str | None = None,
              progress: Progress = None) -> DatasetRecords:
    """Parse COCO JSON (file or dataset folder) into records; images must exist on disk."""
    path = Path(path)
    files = find_coco_files(path) if path.is_dir() else [path]
    out = DatasetRecords()
    for i, f in enumerate(files):
        sub = _read_one(f, images, split, _part_progress(progress, i, len(files)))
        for c in sub.classes:
            if c not in out.classes:
                out.classes.append(c)
        out.images.extend(sub.images)
    report(progress, 1.0)
    return out


def _part_progress(progress: Progress, i: int, n: int) -> Progress:
    """Progress of file i of n reported as its share of the whole."""
    def part(x: float) -> None:
        report(progress, (i + x) / n)
    return part


def _read_one(path: Path, images: Path | None, split: str | None, progress: Progress) -> DatasetRecords:
    """One COCO JSON file. Tries the typed decode first (msgspec checks the 50,000 annotations'
    types in C, several times faster than json.loads + Python checks); any file it does not
    take, or any problem found on the way, sends the file through the plain path, which alone
    words the errors -- so both paths give the same records, and errors are always the plain
    path's."""
    raw = read_bytes(path)
    if _DECODER is not None:
        try:
            doc = _DECODER.decode(raw)
        except (msgspec.DecodeError, msgspec.ValidationError):
            doc = None  # malformed, or valid but unusual (BOM, 640.0 as a width...): plain path
        if doc is not None:
            top = {k: v for k, v in (("categories", doc.categories), ("images", doc.images))
                   if v is not msgspec.UNSET}
            try:
                return _read_doc(path, top, doc.annotations, images, split, progress, typed=True)
            except _Plain:
                pass
    plain = get_dict(load_json(path, raw), path, "(top level)")
    return _read_doc(path, plain, None, images, split, progress, typed=False)


def _read_doc(path: Path, doc: dict, anns: list | None, images: Path | None, split: str | None,
              progress: Progress, typed: bool) -> DatasetRecords:
    """Categories, images, then annotations (`anns` None: the plain path takes them from doc)."""
    word = _split_word(path)
    if split is not None:
        the_split = check_split(split)
    else:
        the_split = (split_alias(word) if word else None) or "train"

    cats = get_list(doc, "categories", path, "categories")
    cat_names: dict[int | str, str] = {}
    classes: list[str] = []
    for i, c in enumerate(cats):
        fld = f"categories[{i}]"
        get_dict(c, path, fld)
        cid = _get_id(c, "id", path, f"{fld}.id")
        name = get_str(c, "name", path, f"{fld}.name").strip()
        if cid in cat_names:
            raise ImportFormatError(path, f"{fld}.id", f"duplicate category id {cid!r}")
        cat_names[cid] = name
        if name not in classes:
            classes.append(name)

    base = path.parent
    search_dirs: list[Path] = []
    if images is not None:
        search_dirs += [Path(images) / word] if word else []
        search_dirs += [Path(images) / the_split, Path(images)]
    else:
        search_dirs += [base]
        if word:  # Datumaro: images/<subset>/; COCO's own: <subset>/ beside annotations/
            search_dirs += [base.parent / "images" / word, base / "images" / word, base.parent / word]
        search_dirs += [base.parent / "images" / the_split, base.parent / "images", base / "images"]

    recs: dict[object, ImageRecord] = {}
    hit_dir: str | None = None
    limit = max_pixels()
    imgs = get_list(doc, "images", path, "images")
    n_total = len(imgs) + 1
    for i, im in enumerate(imgs):
        fld = f"images[{i}]"
        get_dict(im, path, fld)
        iid = _get_id(im, "id", path, f"{fld}.id")
        if iid in recs:
            raise ImportFormatError(path, f"{fld}.id", f"duplicate image id {iid!r}")
        name = get_str(im, "file_name", path, f"{fld}.file_name")
        rel = name.replace("\\", "/")
        if rel.startswith("/") or ".." in rel.split("/") or (len(rel) > 1 and rel[1] == ":"):
            # absolute or '..' paths (some tools write them) are never followed: only the file
            # name is looked up in the images folders
            rel = rel.rsplit("/", 1)[-1]
            if rel in ("", "..", "."):
                raise ImportFormatError(path, f"{fld}.file_name", f"'{name}' names no file")
        file = None
        for d in ([hit_dir] if hit_dir else []) + search_dirs:  # last hit's folder first
            f = os.path.join(d, rel)
            if os.path.isfile(f):
                file, hit_dir = Path(f), os.fspath(d)
                break
        if file is None:
            file = find_image([Path(d) / Path(rel).name for d in search_dirs])
        if file is None:
            raise ImportFormatError(path, f"{fld}.file_name", f"image file '{name}' not found "
                                    f"(looked in {', '.join(str(d) for d in dict.fromkeys(search_dirs))})")
        w, h = im.get("width"), im.get("height")
        if (type(w) is int and type(h) is int and 0 < w <= MAX_IMAGE_SIZE and 0 < h <= MAX_IMAGE_SIZE
                and w * h <= limit):
            pass  # what stated_size would return; it words the problem in every other case
        elif "width" in im or "height" in im:
            w, h = stated_size(im.get("width"), im.get("height"), path, f"{fld}.width", f"{fld}.height")
        else:
            w, h = image_size(file)
        recs[iid] = ImageRecord(name=rel, width=w, height=h, file=file, split=the_split)
        if i % 500 == 0:
            report(progress, i / n_total)

    if anns is None:
        anns = get_list(doc, "annotations", path, "annotations", required=False)
    (_add_typed if typed else _add_plain)(anns, path, recs, cat_names)
    report(progress, 1.0)
    return DatasetRecords(classes=classes, images=list(recs.values()))


def _fast_images(recs: dict) -> dict:
    """Per image: (width, height, width + slop, height + slop, append to its boxes), so the
    annotation loops look each image up once and read no attributes."""
    slop = BOX_SLOP_PX
    return {iid: (float(r.width), float(r.height), r.width + slop, r.height + slop,
                  r.boxes.append) for iid, r in recs.items()}


def _add_plain(anns: list, path: Path, recs: dict, cat_names: dict) -> None:
    """Annotations as json.loads gave them (any types): the fast path takes the common
    well-formed annotation; anything unusual goes through _read_ann, which names the problem."""
    slop = BOX_SLOP_PX
    fast_get, cat_get, num, id_types = _fast_images(recs).get, cat_names.get, _NUM, _ID_TYPES
    for i, a in enumerate(anns):
        if (type(a) is dict and "score" not in a and "attributes" not in a
                and not a.get("segmentation")):
            iid, cid, bbox = a.get("image_id"), a.get("category_id"), a.get("bbox")
            if (type(iid) in id_types and type(cid) in id_types and type(bbox) is list
                    and len(bbox) == 4):
                x, y, w, h = bbox
                im, cls = fast_get(iid), cat_get(cid)
                if (im is not None and cls is not None and type(x) in num and type(y) in num
                        and type(w) in num and type(h) in num and w > 0 and h > 0
                        and x >= -slop and y >= -slop):
                    fw, fh, lim_w, lim_h, add = im
                    x2, y2 = x + w, y + h
                    if x2 <= lim_w and y2 <= lim_h:
                        x1, y1 = (float(x) if x > 0 else 0.0), (float(y) if y > 0 else 0.0)
                        x2 = float(x2) if x2 < fw else fw
                        y2 = float(y2) if y2 < fh else fh
                        if x1 < x2 and y1 < y2:
                            add(BoxRecord(cls, x1, y1, x2, y2))
                            continue
        box, rec = _read_ann(a, i, path, recs, cat_names)
        rec.boxes.append(box)


def _add_typed(anns: list, path: Path, recs: dict, cat_names: dict) -> None:
    """Annotations from the typed decode (ids int | str, bbox four floats): the same fast
    path as _add_plain without the type checks; anything else goes through _read_ann, and
    if that finds a problem the whole file is read again by the plain path (raise _Plain),
    whose error message is the one users see."""
    slop, unset = BOX_SLOP_PX, msgspec.UNSET
    fast_get, cat_get = _fast_images(recs).get, cat_names.get
    for i, a in enumerate(anns):
        score, attrs, seg = a.score, a.attributes, a.segmentation
        if score is unset and attrs is unset and (seg is unset or not seg):
            im, cls = fast_get(a.image_id), cat_get(a.category_id)
            x, y, w, h = a.bbox
            if (im is not None and cls is not None and w > 0 and h > 0
                    and x >= -slop and y >= -slop):
                fw, fh, lim_w, lim_h, add = im
                x2, y2 = x + w, y + h
                if x2 <= lim_w and y2 <= lim_h:
                    x1, y1 = (x if x > 0 else 0.0), (y if y > 0 else 0.0)
                    if x2 > fw:
                        x2 = fw
                    if y2 > fh:
                        y2 = fh
                    if x1 < x2 and y1 < y2:
                        add(BoxRecord(cls, x1, y1, x2, y2))
                        continue
        d = {"image_id": a.image_id, "category_id": a.category_id, "bbox": list(a.bbox)}
        if score is not unset:
            d["score"] = score
        if attrs is not unset:
            d["attributes"] = attrs
        if seg is not unset:
            d["segmentation"] = seg
        try:
            box, rec = _read_ann(d, i, path, recs, cat_names)
        except ImportFormatError:
            raise _Plain from None
        rec.boxes.append(box)


class _Plain(Exception):
    """The typed path met something only the plain path may word: read the file again."""


if _HAVE_MSGSPEC:
    class _Ann(msgspec.Struct):
        """The annotation fields we read (others are skipped without being built)."""

        image_id: int | str
        category_id: int | str
        bbox: tuple[float, float, float, float]
        score: Any = msgspec.UNSET
        attributes: Any = msgspec.UNSET
        segmentation: Any = msgspec.UNSET

    class _Doc(msgspec.Struct):
        categories: Any = msgspec.UNSET
        images: Any = msgspec.UNSET
        annotations: list[_Ann] = []  # noqa: RUF012 (msgspec copies mutable defaults)

    _DECODER: msgspec.json.Decoder[_Doc] | None = msgspec.json.Decoder(_Doc)
else:  # pragma: no cover - viser depends on msgspec, so it is installed with hazardnav
    _DECODER = None


_ID_TYPES = (int, str)
_NUM = (int, float)


def _read_ann(a: object, i: int, path: Path, recs: dict, cat_names: dict) -> tuple[BoxRecord, ImageRecord]:
    """One annotation, checked field by field (every problem raises naming the field)."""
    fld = f"annotations[{i}]"
    if type(a) is not dict:
        raise ImportFormatError(path, fld, f"expected an object, got {type_name(a)}")
    iid = _get_id(a, "image_id", path, f"{fld}.image_id")
    rec = recs.get(iid)
    if rec is None:
        raise ImportFormatError(path, f"{fld}.image_id", f"no image with id {iid!r}")
    cid = _get_id(a, "category_id", path, f"{fld}.category_id")
    cls = cat_names.get(cid)
    if cls is None:
        raise ImportFormatError(path, f"{fld}.category_id", f"no category with id {cid!r}")
    bbox = a.get("bbox")
    if type(bbox) is not list or len(bbox) != 4:
        got = f"{len(bbox)}" if isinstance(bbox, list) else type_name(bbox)
        raise ImportFormatError(path, f"{fld}.bbox", f"expected 4 numbers, got {got}")
    x, y, w, h = (as_number(v, path, f"{fld}.bbox[{k}]") for k, v in enumerate(bbox))
    if w <= 0 or h <= 0:
        raise ImportFormatError(path, f"{fld}.bbox", f"width and height must be > 0, got {w:g} x {h:g}")
    extra: dict[str, Any] = {}
    if "score" in a and a["score"] is not None:
        extra["score"] = as_number(a["score"], path, f"{fld}.score")
    attrs = a.get("attributes")
    if isinstance(attrs, dict) and attrs.get("occlusion") is not None:
        extra["occlusion"] = occlusion_value(attrs["occlusion"], path, f"{fld}.attributes.occlusion")
    box = check_box(path, f"{fld}.bbox", cls, x, y, x + w, y + h, rec.width, rec.height, **extra)
    seg = a.get("segmentation")
    if seg:  # [] / {} / null: no mask
        box.mask = _read_segmentation(seg, rec, path, f"{fld}.segmentation")
    return box, rec


def _read_segmentation(seg: object, rec: ImageRecord, path: Path, field: str) -> Mask:
    """COCO `segmentation`: polygons (a list of flat [x0, y0, ...] rings) or an RLE object."""
    if isinstance(seg, list):
        return read_mask({"polygons": seg}, rec.width, rec.height, path, field)
    if isinstance(seg, dict):
        if "counts" not in seg or "size" not in seg:
            raise ImportFormatError(path, field, "an RLE needs 'counts' and 'size'")
        size = seg["size"]
        if (not isinstance(size, list) or len(size) != 2
                or not all(type(v) is int for v in size)):
            raise ImportFormatError(path, f"{field}.size", "expected [height, width] integers")
        return read_mask({"rle": {"size": size, "counts": seg["counts"]}}, rec.width,
                         rec.height, path, field)
    raise ImportFormatError(path, field, f"expected a list of polygons or an RLE object, got "
                            f"{type_name(seg)}")


def _write_segmentation(mask: Mask | None, width: int, height: int
                        ) -> tuple[list | dict, float | None]:
    """(COCO `segmentation`, area) of a box's mask: its polygons when it has them, else its
    RLE; ([], None) for none."""
    if mask is None:
        return [], None
    area = float(mask_area(mask, height, width))
    if "polygons" in mask:
        return [list(r) for r in mask["polygons"]], area
    return {"size": list(mask["rle"]["size"]), "counts": mask["rle"]["counts"]}, area


def _get_id(obj: dict, key: str, path: Path, field: str) -> int | str:
    if key not in obj:
        raise ImportFormatError(path, field, "missing")
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, int | str) or (isinstance(v, str) and not v):
        raise ImportFormatError(path, field, f"expected an integer id, got {type_name(v)}")
    return v


def write_coco(records: DatasetRecords, out_dir: Path, progress: Progress = None) -> None:
    """Write `annotations/instances_<split>.json` + `images/<split>/` (Datumaro's COCO layout)."""
    out_dir = Path(out_dir)
    classes = all_classes(records)
    cat_id = {c: i + 1 for i, c in enumerate(classes)}
    categories = [{"id": cat_id[c], "name": c, "supercategory": ""} for c in classes]
    names = unique_names(records.images, flat=False, per_split=True)
    splits = [s for s in SPLITS if any(im.split == s for im in records.images)] or ["train"]
    (out_dir / "annotations").mkdir(parents=True, exist_ok=True)
    done = 0
    for split in splits:
        images: list[dict[str, Any]] = []
        annotations: list[dict[str, Any]] = []
        for im, name in zip(records.images, names, strict=True):
            if im.split != split:
                continue
            iid = len(images) + 1
            write_image(im, out_dir / "images" / split / name)
            images.append({"id": iid, "file_name": name, "width": im.width, "height": im.height})
            for b in im.boxes:
                w, h = b.x2 - b.x1, b.y2 - b.y1
                seg, area = _write_segmentation(b.mask, im.width, im.height)
                ann = {"id": len(annotations) + 1, "image_id": iid, "category_id": cat_id[b.class_name],
                       "bbox": [b.x1, b.y1, w, h], "area": w * h if area is None else area,
                       "iscrowd": 0, "segmentation": seg}
                if b.score is not None:
                    ann["score"] = b.score
                if b.occlusion != "unknown":
                    ann["attributes"] = {"occlusion": b.occlusion}
                annotations.append(ann)
            done += 1
            if done % 200 == 0:
                report(progress, done / max(1, len(records.images)))
        doc = {"info": {"description": "exported by hazardnav"}, "licenses": [],
               "categories": categories, "images": images, "annotations": annotations}
        (out_dir / "annotations" / f"instances_{split}.json").write_text(json.dumps(doc))
    report(progress, 1.0)
