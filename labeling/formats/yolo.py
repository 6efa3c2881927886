"""YOLO text labels <-> records.

Reading finds, under the dataset folder:
- class names from `data.yaml` (Ultralytics / Roboflow: `names` as a list or {index: name}),
  else `obj.names` (Darknet / CVAT), else `classes.txt`;
- the images: listed by `obj.data`'s train/valid/test list files when there is an `obj.data`
  (Darknet layout; paths there start with `data/`, which means the dataset folder), otherwise
  every image file in the tree;
- each image's label file: the same path with the last `images` folder replaced by `labels`
  (Ultralytics), or `Images` by `Annotations` (Datumaro's loose layout), or the `.txt` beside
  the image (Darknet). An image with no label file is a background image (no boxes); a label
  file with no image is an error.
- the split from the path (`images/val/`, `valid/images/`, `obj_train_data/`) or the list
  (`train.txt`), else `train` (or `--split`);
- the image's name: its path after the outermost `images` folder and the split folder, so a
  stored name with folders of its own ("cam 1/images/a.png") comes back whole.

A line is `class cx cy w h` normalised to 0..1 (a 6th number is a score). A line with more
numbers (an even count, at least six) is an Ultralytics segment `class x1 y1 x2 y2 ...`: the
polygon, normalised, is the box's mask and its extent the box. Writing produces the Ultralytics
layout: `images/<split>/`, `labels/<split>/<stem>.txt`, `data.yaml` with `names`. Numbers are
written with 8 decimals, so a round trip is exact to about 1e-8 of the image size (stated
tolerance: 1e-4 relative).

Segments (write_yolo's `segments`): Ultralytics reads a label file either as boxes or, when any
line is a polygon, as segments for every line, so a dataset is one or the other. By default
(None) the export writes segments when any exported box has a mask, else boxes; True or False
force it. In a segment export every box is a polygon line: its mask (one ring: several rings
joined by zero-width cuts as Ultralytics' converter joins them, an RLE-only mask traced), or
its rectangle's four corners when it has none; the box read back is the polygon's extent, and
a segment that is exactly an axis-aligned rectangle (four corners) reads back as a box without
a mask (such a mask says nothing its box does not), so a mixed dataset round-trips.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from labeling.errors import ImportFormatError
from labeling.formats.common import (
    Progress,
    all_classes,
    check_box,
    check_split,
    fmt_num,
    image_size,
    is_image_name,
    read_text,
    report,
    split_alias,
    unique_names,
    walk_files,
    write_image,
)
from labeling.formats.mask_io import export_rings, polygon_mask, single_ring
from labeling.records import SPLITS, BoxRecord, DatasetRecords, ImageRecord

_META_TXT = {"obj.names", "classes.txt", "train.txt", "valid.txt", "val.txt", "test.txt"}


def read_class_names(root: Path) -> list[str]:
    for y in sorted(root.glob("*.yaml")) + sorted(root.glob("*.yml")):
        try:
            doc = yaml.safe_load(read_text(y))
        except yaml.YAMLError as e:
            raise ImportFormatError(y, None, f"invalid YAML: {str(e).splitlines()[0]}") from None
        if not isinstance(doc, dict) or "names" not in doc:
            continue
        names = doc["names"]
        if isinstance(names, dict):
            try:
                keys = sorted(names, key=int)
            except (TypeError, ValueError):
                raise ImportFormatError(y, "names", "keys of the names mapping must be class indices") from None
            if [int(k) for k in keys] != list(range(len(keys))):
                raise ImportFormatError(y, "names", "class indices must be 0..N-1 without gaps")
            names = [names[k] for k in keys]
        if not isinstance(names, list) or not names:
            raise ImportFormatError(y, "names", "expected a non-empty list of class names")
        out = []
        for i, n in enumerate(names):
            if isinstance(n, bool) or not isinstance(n, str | int | float) or not str(n).strip():
                raise ImportFormatError(y, f"names[{i}]", f"expected a class name, got {n!r}")
            out.append(str(n).strip())
        if "nc" in doc and doc["nc"] != len(out):
            raise ImportFormatError(y, "nc", f"says {doc['nc']!r} classes but names lists {len(out)}")
        return out
    for cand in ("obj.names", "classes.txt", "labels.txt"):
        f = root / cand
        if f.is_file():
            names = [ln.strip() for ln in read_text(f).splitlines() if ln.strip()]
            if not names:
                raise ImportFormatError(f, None, "no class names in the file")
            return names
    data = root / "obj.data"
    if data.is_file():
        kv = _read_obj_data(data)
        if "names" in kv:
            names_file = _resolve_data_path(root, kv["names"])
            if names_file is not None and names_file.is_file():
                return [ln.strip() for ln in read_text(names_file).splitlines() if ln.strip()]
    raise ImportFormatError(root, None, "no class names found (need data.yaml with 'names', "
                            "obj.names or classes.txt)")


def _read_obj_data(path: Path) -> dict[str, str]:
    out = {}
    for n, line in enumerate(read_text(path).splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if "=" not in line:
            raise ImportFormatError(path, f"line {n}", f"expected 'key = value', got {line[:40]!r}")
        k, v = line.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _resolve_data_path(root: Path, p: str) -> Path | None:
    """Darknet paths are relative to darknet's cwd and start with `data/` = the dataset folder."""
    p = p.replace("\\", "/")
    parts = [x for x in p.split("/") if x not in ("", ".")]
    if ".." in parts or p.startswith("/"):
        return None
    cands = [root.joinpath(*parts)]
    if parts and parts[0] == "data":
        cands.append(root.joinpath(*parts[1:]))
    for c in cands:
        if c.exists():
            return c
    return cands[-1]


def _split_from_parts(parts: tuple[str, ...]) -> str | None:
    """The split the layout gives a file: the folder just inside (Ultralytics `images/val/`) or
    just outside (Roboflow `valid/images/`) the outermost `images` folder; else the innermost
    folder that names one (`obj_train_data/`, `val/`)."""
    low = [p.lower() for p in parts[:-1]]
    if "images" in low:
        i = low.index("images")
        for j in (i + 1, i - 1):
            if 0 <= j < len(low) and j != i and split_alias(parts[j]) and (j < len(parts) - 1):
                return split_alias(parts[j])
    for part in reversed(parts[:-1]):
        s = split_alias(part)
        if s:
            return s
        m = re.match(r"^obj_(\w+?)_data$", part)
        if m and split_alias(m.group(1)):
            return split_alias(m.group(1))
    return None


def _label_candidates(img: Path, root: Path) -> list[Path]:
    """Where an image's label file may be: its path with an `images` folder (the outermost
    first: the layout's, not one inside an image's own name) replaced by `labels`, `Images` by
    `Annotations`, `JPEGImages` by `labels`; then the `.txt` beside it."""
    rel = list(img.relative_to(root).parts)
    out = []
    for i in range(len(rel) - 1):
        for src, dst in (("images", "labels"), ("Images", "Annotations"), ("JPEGImages", "labels")):
            if rel[i] == src or (src == "images" and rel[i].lower() == "images"):
                out.append(root.joinpath(*rel[:i], dst, *rel[i + 1:]).with_suffix(".txt"))
    out.append(img.with_suffix(".txt"))
    return out


def _name_of(rel: Path) -> str:
    """The image's name: its path after the layout's (outermost) `images` folder and split
    folder, so a name with folders of its own ("cam 1/images/a.png") comes back whole."""
    parts = list(rel.parts)
    low = [p.lower() for p in parts]
    if "images" in low[:-1]:
        i = low.index("images")
        rest = parts[i + 1:]
        if len(rest) > 1 and split_alias(rest[0]):
            rest = rest[1:]
        return "/".join(rest)
    return parts[-1]


def read_yolo(path: Path, images: Path | None = None, *, split: str | None = None,
              progress: Progress = None) -> DatasetRecords:
    """Parse a YOLO dataset folder (Ultralytics, Roboflow, Darknet/CVAT or Datumaro loose)."""
    root = Path(path)
    if not root.is_dir():
        raise ImportFormatError(root, None, "expected a YOLO dataset folder (or a .zip of one)")
    classes = read_class_names(root)
    forced = check_split(split) if split else None

    listed: list[tuple[Path, str | None]] = []
    obj_data = root / "obj.data"
    if obj_data.is_file():
        kv = _read_obj_data(obj_data)
        for key, sp in (("train", "train"), ("valid", "val"), ("val", "val"), ("test", "test")):
            if key not in kv:
                continue
            lst = _resolve_data_path(root, kv[key])
            if lst is None or not lst.is_file():
                raise ImportFormatError(obj_data, key, f"image list '{kv[key]}' not found")
            for n, line in enumerate(read_text(lst).splitlines(), 1):
                line = line.strip()
                if not line:
                    continue
                img = _resolve_data_path(root, line)
                if img is None or not img.is_file():
                    raise ImportFormatError(lst, f"line {n}", f"image file '{line}' not found")
                listed.append((img, sp))
    else:
        listed = [(p, None) for p in walk_files(root) if is_image_name(p)]

    used_labels: set[Path] = set()
    out = DatasetRecords(classes=classes)
    for i, (img, listed_split) in enumerate(listed):
        rel = img.relative_to(root)
        the_split = forced or listed_split or _split_from_parts(rel.parts) or "train"
        label = next((c for c in _label_candidates(img, root) if c.is_file()), None)
        w, h = image_size(img)
        rec = ImageRecord(name=_name_of(rel), width=w, height=h, file=img, split=the_split)
        if label is not None:
            used_labels.add(label.resolve())
            rec.boxes = _parse_label_file(label, classes, w, h)
        out.images.append(rec)
        if i % 100 == 0:
            report(progress, i / max(1, len(listed)))

    for p in walk_files(root):
        fn = p.name
        low = {q.lower() for q in p.parent.relative_to(root).parts}
        in_label_dir = bool(low & {"labels", "annotations"}) or any(
            re.match(r"^obj_\w+_data$", q) for q in low)
        if (in_label_dir and p.suffix == ".txt" and fn not in _META_TXT
                and not fn.lower().startswith("readme") and p.resolve() not in used_labels):
            raise ImportFormatError(p, None, "label file has no matching image")
    report(progress, 1.0)
    return out


def _parse_label_file(path: Path, classes: list[str], w: int, h: int) -> list:
    boxes = []
    for n, line in enumerate(read_text(path).splitlines(), 1):
        tok = line.split()
        if not tok:
            continue
        fld = f"line {n}"
        try:
            cls = int(tok[0])
        except ValueError:
            raise ImportFormatError(path, fld, f"class index must be an integer, got {tok[0][:20]!r}") from None
        if not 0 <= cls < len(classes):
            raise ImportFormatError(path, fld, f"class index {cls} out of range 0..{len(classes) - 1}")
        try:
            nums = [float(t) for t in tok[1:]]
        except ValueError:
            raise ImportFormatError(path, fld, "expected numbers after the class index") from None
        if any(v != v or v in (float("inf"), float("-inf")) for v in nums):
            raise ImportFormatError(path, fld, "numbers must be finite")
        score = None
        mask = None
        if len(nums) in (4, 5):
            cx, cy, bw, bh = nums[:4]
            if len(nums) == 5:
                score = nums[4]
            if bw <= 0 or bh <= 0:
                raise ImportFormatError(path, fld, f"width and height must be > 0, got {bw:g} {bh:g}")
            x1, x2 = (cx - bw / 2) * w, (cx + bw / 2) * w
            y1, y2 = (cy - bh / 2) * h, (cy + bh / 2) * h
        elif len(nums) >= 6 and len(nums) % 2 == 0:
            xs, ys = nums[0::2], nums[1::2]
            x1, x2 = min(xs) * w, max(xs) * w
            y1, y2 = min(ys) * h, max(ys) * h
            if not _is_rectangle(nums):
                mask = polygon_mask([[v * (h if k % 2 else w) for k, v in enumerate(nums)]], w,
                                    h, path, fld)
        else:
            raise ImportFormatError(path, fld, f"expected 'class cx cy w h', got {len(tok)} "
                                    f"values (or a segment 'class x1 y1 x2 y2 x3 y3 ...')")
        box = check_box(path, fld, classes[cls], x1, y1, x2, y2, w, h, score=score)
        box.mask = mask
        boxes.append(box)
    return boxes


def _is_rectangle(nums: list[float]) -> bool:
    """Whether a segment is the four corners of an axis-aligned rectangle (in any order)."""
    if len(nums) != 8:
        return False
    xs, ys = sorted(set(nums[0::2])), sorted(set(nums[1::2]))
    return (len(xs) == 2 and len(ys) == 2
            and set(zip(nums[0::2], nums[1::2], strict=True)) == {(x, y) for x in xs for y in ys})


def _segment_line(b: BoxRecord, width: int, height: int) -> list[float]:
    """A box as one Ultralytics segment polygon, normalised: its mask, else its corners."""
    rings = export_rings(b, width, height)
    ring = single_ring(rings) if rings else [b.x1, b.y1, b.x2, b.y1, b.x2, b.y2, b.x1, b.y2]
    return [v / (height if k % 2 else width) for k, v in enumerate(ring)]


def write_yolo(records: DatasetRecords, out_dir: Path, progress: Progress = None, *,
               segments: bool | None = None) -> None:
    """Ultralytics layout: images/<split>/, labels/<split>/*.txt, data.yaml. `segments`:
    polygon lines instead of boxes (None: when any box has a mask; module docstring)."""
    out_dir = Path(out_dir)
    if segments is None:
        segments = any(b.mask is not None for im in records.images for b in im.boxes)
    classes = all_classes(records)
    idx = {c: i for i, c in enumerate(classes)}
    names = unique_names(records.images, flat=False, per_split=True, by_stem=True)
    for k, (im, name) in enumerate(zip(records.images, names, strict=True)):
        write_image(im, out_dir / "images" / im.split / name)
        lines = []
        for b in im.boxes:
            if segments:
                pts = " ".join(fmt_num(v, 8) for v in _segment_line(b, im.width, im.height))
                lines.append(f"{idx[b.class_name]} {pts}")
                continue
            cx, cy = (b.x1 + b.x2) / 2 / im.width, (b.y1 + b.y2) / 2 / im.height
            bw, bh = (b.x2 - b.x1) / im.width, (b.y2 - b.y1) / im.height
            vals = " ".join(fmt_num(v, 8) for v in (cx, cy, bw, bh))
            lines.append(f"{idx[b.class_name]} {vals}")
        lab = (out_dir / "labels" / im.split / name).with_suffix(".txt")
        lab.parent.mkdir(parents=True, exist_ok=True)
        lab.write_text("".join(ln + "\n" for ln in lines))
        if k % 200 == 0:
            report(progress, k / max(1, len(records.images)))
    doc: dict = {"path": "."}
    for s in SPLITS:
        if any(im.split == s for im in records.images):
            doc[s] = f"images/{s}"
            (out_dir / "images" / s).mkdir(parents=True, exist_ok=True)
    doc["nc"] = len(classes)
    doc["names"] = dict(enumerate(classes))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "data.yaml").write_text(yaml.safe_dump(doc, sort_keys=False, allow_unicode=True))
    report(progress, 1.0)
