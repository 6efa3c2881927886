"""Helpers every format shares: strict field access, box checks, image headers, progress.

Every problem in a file being imported becomes `ImportFormatError(file, field, message)`, so a
user reads *which* file and *which* field is wrong. The helpers here are the one place that
decides what "a number", "a box inside the image" and "an image" mean for all formats.

Box policy (all formats): coordinates must be finite numbers; a box may stick out of the image by
at most `BOX_SLOP_PX` (1 px: rounding in other tools' exports) and is then clipped to the image;
anything further out is an error. After clipping x1 < x2 and y1 < y2 must hold (no empty boxes).
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, Literal, overload

from labeling.errors import ImportFormatError, ValidationError
from labeling.limits import check_pixels
from labeling.records import OCCLUSION_LEVELS, SPLITS, BoxRecord, DatasetRecords, ImageRecord

BOX_SLOP_PX = 1.0
MAX_IMAGE_SIZE = 1_000_000  # px: a larger width or height is a corrupt file, not an image
IMAGE_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".gif")

Progress = Callable[[float], None] | None

_SPLIT_ALIASES = {"train": "train", "training": "train", "val": "val", "valid": "val",
                  "validation": "val", "test": "test", "testing": "test"}


def split_alias(word: str) -> str | None:
    """'valid' / 'Validation' / 'train2017' ... -> one of SPLITS, or None if the word names none."""
    w = word.lower()
    if w in _SPLIT_ALIASES:
        return _SPLIT_ALIASES[w]
    m = re.match(r"^([a-z]+)[-_]?\d+$", w)  # COCO's train2017 / val2014
    return _SPLIT_ALIASES.get(m.group(1)) if m else None


def check_split(split: str) -> str:
    s = split_alias(split)
    if s is None or s not in SPLITS:
        raise ImportFormatError("--split", None, f"unknown split '{split}' (use {', '.join(SPLITS)})")
    return s


def report(progress: Progress, fraction: float) -> None:
    if progress is not None:
        progress(min(1.0, max(0.0, fraction)))


def read_bytes(path: Path) -> bytes:
    """A file's bytes; a file that cannot be read is an ImportFormatError naming it."""
    try:
        return Path(path).read_bytes()
    except OSError as e:
        raise ImportFormatError(path, None, f"cannot read file: {e.strerror or e}") from None


def load_json(path: Path, data: bytes | None = None) -> Any:
    """Parse a JSON file strictly (NaN/Infinity are refused: they are not JSON)."""

    def bad_constant(name: str) -> Any:
        raise ValueError(f"{name} is not valid JSON")

    raw = data if data is not None else read_bytes(path)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ImportFormatError(path, None, f"not UTF-8 text (byte {e.start})") from None
    try:
        return json.loads(text, parse_constant=bad_constant)
    except json.JSONDecodeError as e:
        raise ImportFormatError(path, None, f"invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    except (ValueError, RecursionError) as e:
        raise ImportFormatError(path, None, f"invalid JSON: {e}") from None


def read_text(path: Path) -> str:
    try:
        return Path(path).read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise ImportFormatError(path, None, f"cannot read file: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ImportFormatError(path, None, f"not UTF-8 text (byte {e.start})") from None


def type_name(v: Any) -> str:
    if v is None:
        return "null"
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "list",
            dict: "object"}.get(type(v), type(v).__name__)


def get_dict(obj: Any, file: Path | str, field: str) -> dict:
    if not isinstance(obj, dict):
        raise ImportFormatError(file, field, f"expected an object, got {type_name(obj)}")
    return obj


def get_list(obj: dict, key: str, file: Path | str, field: str, required: bool = True) -> list:
    if key not in obj:
        if required:
            raise ImportFormatError(file, field, "missing")
        return []
    v = obj[key]
    if not isinstance(v, list):
        raise ImportFormatError(file, field, f"expected a list, got {type_name(v)}")
    return v


@overload
def get_str(obj: dict, key: str, file: Path | str, field: str,
            required: Literal[True] = True) -> str: ...
@overload
def get_str(obj: dict, key: str, file: Path | str, field: str,
            required: bool) -> str | None: ...
def get_str(obj: dict, key: str, file: Path | str, field: str,
            required: bool = True) -> str | None:
    """obj[key], a non-empty string; missing: ImportFormatError, or None when not required."""
    if key not in obj:
        if required:
            raise ImportFormatError(file, field, "missing")
        return None
    v = obj[key]
    if not isinstance(v, str) or not v.strip():
        raise ImportFormatError(file, field, f"expected a non-empty string, got {type_name(v)}")
    return v


def as_number(v: Any, file: Path | str, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ImportFormatError(file, field, f"expected a number, got {type_name(v)}")
    f = float(v) if not isinstance(v, int) or abs(v) < 2**62 else math.inf
    if not math.isfinite(f):
        raise ImportFormatError(file, field, f"expected a finite number, got {v!r}")
    return f


def parse_number(text: Any, file: Path, field: str) -> float:
    """A number written as text (XML, YOLO lines)."""
    if not isinstance(text, str):
        raise ImportFormatError(file, field, "missing")
    try:
        f = float(text.strip())
    except ValueError:
        raise ImportFormatError(file, field, f"expected a number, got {text.strip()[:40]!r}") from None
    if not math.isfinite(f):
        raise ImportFormatError(file, field, f"expected a finite number, got {text.strip()!r}")
    return f


def as_size(v: Any, file: Path, field: str) -> int:
    """A positive integer image dimension (2.0 is accepted as 2, 2.5 is not)."""
    f = as_number(v, file, field)
    if f != int(f) or f <= 0:
        raise ImportFormatError(file, field, f"expected a positive integer, got {v!r}")
    if f > MAX_IMAGE_SIZE:
        raise ImportFormatError(file, field, f"implausible image size {v!r}")
    return int(f)


def pixel_limit(width: int, height: int, file: object, field: str | None = None) -> None:
    """Refuse a stated or header size over the pixel limit (labeling/limits.py) before anything
    decodes the image: a 20000x20000 PNG is kilobytes on disk and gigabytes decoded."""
    try:
        check_pixels(width, height, "image")
    except ValidationError as e:
        raise ImportFormatError(file, field, str(e).removeprefix("image: ")) from None


def stated_size(w: Any, h: Any, file: Path, wfield: str, hfield: str) -> tuple[int, int]:
    """An annotation's own (width, height), each a positive integer, within the pixel limit
    (the header is not read when the annotation states the size, so the limit is checked here)."""
    width, height = as_size(w, file, wfield), as_size(h, file, hfield)
    pixel_limit(width, height, file, f"{wfield}, {hfield}")
    return width, height


def occlusion_value(v: Any, file: Path, field: str, aliases: dict | None = None) -> str:
    """An occlusion level as the store keeps it; an unknown value is refused naming it (it used
    to become "unknown" without a word, and the user's labels were lost)."""
    if isinstance(v, str) and v.strip().lower() in OCCLUSION_LEVELS:
        return v.strip().lower()
    key = v.strip() if isinstance(v, str) else v
    if aliases and not isinstance(key, bool) and key in aliases:
        return aliases[key]
    accepted = list(OCCLUSION_LEVELS) + [str(a) for a in (aliases or {})]
    raise ImportFormatError(file, field, f"unknown occlusion level {v!r} (accepted: {', '.join(accepted)})")


def printable(text: object) -> str:
    """Text safe to print and to store: the bytes of a file name that is not UTF-8 (which
    Python keeps as lone surrogates) shown as \\xNN, instead of a UnicodeEncodeError later."""
    s = str(text)
    try:
        s.encode("utf-8")
        return s
    except UnicodeEncodeError:
        pass
    try:
        return s.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:
        return s.encode("utf-8", "backslashreplace").decode("utf-8")


def check_box(file: Path, field: str, cls: str, x1: float, y1: float, x2: float, y2: float,
              width: int, height: int, **extra: Any) -> BoxRecord:
    """Validate a pixel xyxy box against its image (see the module docstring for the policy)."""
    for v in (x1, y1, x2, y2):
        if not math.isfinite(v):
            raise ImportFormatError(file, field, f"box coordinate {v!r} is not a finite number")
    if x1 < -BOX_SLOP_PX or y1 < -BOX_SLOP_PX or x2 > width + BOX_SLOP_PX or y2 > height + BOX_SLOP_PX:
        raise ImportFormatError(
            file, field,
            f"box ({x1:g}, {y1:g}, {x2:g}, {y2:g}) lies outside the {width}x{height} image")
    x1, y1 = max(0.0, x1), max(0.0, y1)
    x2, y2 = min(float(width), x2), min(float(height), y2)
    if not (x1 < x2 and y1 < y2):
        raise ImportFormatError(
            file, field, f"empty box ({x1:g}, {y1:g}, {x2:g}, {y2:g}): need x1 < x2 and y1 < y2")
    return BoxRecord(class_name=cls, x1=x1, y1=y1, x2=x2, y2=y2, **extra)


_PIL_LOCK = threading.Lock()


def open_lazily(src: Any) -> Any:
    """A PIL image opened from its header only, without PIL's own decompression-bomb check
    (which refuses some sizes before ours could name the file and the limit, and others not at
    all): every caller checks the size against labeling/limits.py before decoding."""
    from PIL import Image

    with _PIL_LOCK:
        saved = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = None
        try:
            return Image.open(src)
        finally:
            Image.MAX_IMAGE_PIXELS = saved


def image_size(path: Path | None = None, data: bytes | None = None, *, label: object = None) -> tuple[int, int]:
    """(width, height) read from the image header only (PIL opens lazily: no full decode)."""
    where = label if label is not None else path
    try:
        src: IO[bytes]
        if data is not None:
            src = io.BytesIO(data)
        elif path is not None:
            src = open(path, "rb")  # noqa: SIM115
        else:
            raise ValueError("image_size needs a path or the data")
    except OSError as e:
        raise ImportFormatError(where, None, f"cannot open image: {e.strerror or e}") from None
    try:
        with src, open_lazily(src) as im:
            w, h = im.size
    except Exception as e:  # PIL raises many types for broken files; all mean "not an image"
        raise ImportFormatError(where, None, f"not a readable image ({type(e).__name__}: {e})") from None
    if w <= 0 or h <= 0:
        raise ImportFormatError(where, None, f"image has size {w}x{h}")
    pixel_limit(int(w), int(h), where)
    return int(w), int(h)


def folder_split(rel: Path) -> str | None:
    """The split a folder on a file's way names (`valid/x.json` -> 'val'), or None."""
    return next((s for s in map(split_alias, rel.parts[:-1]) if s), None)


def read_per_file(files: list[Path], root: Path, classes: list[str],
                  split_for: Callable[[Path], str], read_one: Callable[[Path, str], ImageRecord],
                  progress: Progress = None) -> DatasetRecords:
    """Records of a format with one annotation file per image (labelme, VOC).

    `split_for(path relative to root)` picks each file's split, `read_one(file, split)` reads
    it; `classes` (say, from a labels.txt) come first, then every other class the boxes name,
    in the order first seen, so the class list is stable from one import to the next."""
    classes = list(classes)
    out = DatasetRecords()
    for i, f in enumerate(files):
        rec = read_one(f, split_for(f.relative_to(root)))
        for b in rec.boxes:
            if b.class_name not in classes:
                classes.append(b.class_name)
        out.images.append(rec)
        if i % 100 == 0:
            report(progress, i / len(files))
    out.classes = classes
    report(progress, 1.0)
    return out


def walk_files(root: Path):
    """Every file under root, sorted, skipping hidden entries and macOS zip debris
    (`__MACOSX/`, `._name`), which are never part of a dataset."""
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != "__MACOSX")
        for fn in sorted(filenames):
            if not fn.startswith("."):
                yield Path(dirpath) / fn


def find_image(candidates: list[Path]) -> Path | None:
    for c in candidates:
        if c.is_file():
            return c
    return None


def is_image_name(p: Path) -> bool:
    return p.suffix.lower() in IMAGE_EXTS


# ---------------------------------------------------------------- writing helpers


def safe_rel_name(name: str) -> str:
    """An image name usable as a relative path inside an export (no '..', no absolute path)."""
    parts = [p for p in name.replace("\\", "/").split("/") if p not in ("", ".", "..")]
    return "/".join(parts) or "image"


def unique_names(images: list[ImageRecord], flat: bool, per_split: bool,
                 by_stem: bool = False) -> list[str]:
    """A file name per image, unique where the layout puts them in one folder.

    `flat`: drop sub-folders; `per_split`: names need only be unique within a split; `by_stem`:
    the name without extension must be unique (YOLO labels / VOC XML are named by stem).
    A clash gets `_<n>` before the extension (so names survive a round trip when they can)."""
    out: list[str] = []
    seen: set[tuple[str, str]] = set()
    for im in images:
        n = safe_rel_name(im.name)
        if flat:
            n = n.rsplit("/", 1)[-1]
        ext = image_ext(im)
        leaf = n.rsplit("/", 1)[-1]
        if "." not in leaf:
            n += ext
        elif _EQUIV.get(leaf.rpartition(".")[2].lower(), "") != _EQUIV.get(ext[1:], ext[1:]):
            n = n.rpartition(".")[0] + ext  # e.g. a .ppm re-encoded as PNG on import

        key_split = im.split if per_split else ""
        base, dot, ext = n.rpartition(".")
        k = 1

        def key(n: str, split: str = key_split) -> tuple[str, str]:
            return (split, (n.rpartition(".")[0] if by_stem else n).lower())

        while key(n) in seen:
            n = f"{base}_{k}{dot}{ext}"
            k += 1
        seen.add(key(n))
        out.append(n)
    return out


_EQUIV = {"jpg": "jpg", "jpeg": "jpg", "jpe": "jpg", "png": "png", "bmp": "bmp", "tif": "tif",
          "tiff": "tif", "webp": "webp", "gif": "gif", "ppm": "ppm", "pgm": "pgm"}


def image_ext(im: ImageRecord) -> str:
    """The extension the image's bytes call for (magic bytes first, then the file's suffix)."""
    head = im.data[:12] if im.data is not None else _head(im.file)
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return ".png"
    if head.startswith(b"\xff\xd8\xff"):
        return ".jpg"
    if head.startswith(b"BM"):
        return ".bmp"
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        return ".tif"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return ".webp"
    return _image_ext_by_name(im)


def _head(file: Path | None) -> bytes:
    if file is None:
        return b""
    try:
        with open(file, "rb") as f:
            return f.read(12)
    except OSError:
        return b""


def _image_ext_by_name(im: ImageRecord) -> str:
    if im.file is not None and Path(im.file).suffix:
        return Path(im.file).suffix.lower()
    if im.data is not None:
        if im.data[:8] == b"\x89PNG\r\n\x1a\n":
            return ".png"
        if im.data[:3] == b"\xff\xd8\xff":
            return ".jpg"
    return ".png"


def write_image(im: ImageRecord, dest: Path) -> None:
    """Put a copy of the image's bytes at `dest`. Never a hard link: an export folder is the
    user's, and editing a file there must not edit the store's (whose name is its sha256);
    a copy-on-write clone where the file system has them, else a plain copy."""
    from labeling.media import copy_file

    dest.parent.mkdir(parents=True, exist_ok=True)
    if dest.exists() or dest.is_symlink():
        dest.unlink()  # (an old export's hard link: unlinking it leaves the store's file)
    if im.data is not None:
        dest.write_bytes(im.data)
        return
    if im.file is None:
        raise ImportFormatError(im.name, "file", "image record has neither a file nor data")
    copy_file(im.file, dest)


def fmt_num(v: float, digits: int = 6) -> str:
    """Short text for a number: 12 not 12.000000, 0.1234 not 0.12340000."""
    s = f"{v:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def all_classes(records: DatasetRecords) -> list[str]:
    """The records' class list plus any class a box uses that the list lacks (order kept)."""
    names = list(dict.fromkeys(records.classes))
    known = set(names)
    for im in records.images:
        for b in im.boxes:
            if b.class_name not in known:
                known.add(b.class_name)
                names.append(b.class_name)
    return names
