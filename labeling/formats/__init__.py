"""Dataset formats: files <-> DatasetRecords. No SQL here; the store turns records into rows.

`read_dataset(fmt, path, images=None, progress=None, **opts)` and
`write_dataset(fmt, records, out_dir, progress=None)` are the two entry points the CLI and the
import/export job kinds call. Every malformed input raises `ImportFormatError` naming the file
and the field. Checks every format shares are made here, once, on the records a reader
returns: a file name that is not UTF-8 is refused (it could not be stored or printed), and an
image or depth file reached through a symbolic link that leads out of the dataset folder (and
the --images folder) is refused unless `follow_symlinks`. `drop_unused_classes` is the rule
for class lists (obj.names, data.yaml, COCO categories, labels.txt) that name classes no box
uses: those are skipped with a warning instead of blocking the import.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

from labeling.bulk import gc_paused
from labeling.errors import ImportFormatError
from labeling.formats.common import printable
from labeling.records import DatasetRecords

READ_FORMATS = ("coco", "yolo", "voc", "labelme", "rgbd", "cvat")
WRITE_FORMATS = ("coco", "yolo", "voc", "labelme", "cvat")
ZIP_FORMATS = ("coco", "yolo", "voc", "labelme", "cvat")


def _reader(fmt: str) -> Callable[..., DatasetRecords]:
    if fmt == "coco":
        from labeling.formats.coco import read_coco as f
    elif fmt == "yolo":
        from labeling.formats.yolo import read_yolo as f
    elif fmt == "voc":
        from labeling.formats.voc import read_voc as f
    elif fmt == "labelme":
        from labeling.formats.labelme import read_labelme as f
    elif fmt == "rgbd":
        from labeling.formats.rgbd import read_rgbd as f
    elif fmt == "cvat":
        from labeling.formats.cvat import read_cvat as f
    else:
        raise ImportFormatError(fmt, None, f"unknown format (known: {', '.join(READ_FORMATS)})")
    return f


def read_dataset(fmt: str, path: Path, images: Path | None = None, *,
                 progress: Callable[[float], None] | None = None, class_map: dict | None = None,
                 follow_symlinks: bool = False, **opts) -> DatasetRecords:
    """Read a dataset in format `fmt` from a file, folder or .zip archive.

    `class_map` renames classes on the way in ({"Stairs": "staircase"}). When `path` is a zip,
    it is extracted (safely) into a temporary folder that lives as long as the returned records
    (`records._workdir`), since the image records point into it.
    """
    path = Path(path)
    reader = _reader(fmt)
    if not path.exists():
        raise ImportFormatError(printable(path), None, "no such file or folder")
    if path.is_file() and path.suffix.lower() == ".zip" and not zipfile.is_zipfile(path):
        raise ImportFormatError(printable(path), None, "not a zip archive (no zip directory found; "
                                "the file is damaged or is something else named .zip)")
    if path.is_file() and zipfile.is_zipfile(path):
        if fmt not in ZIP_FORMATS:
            raise ImportFormatError(path, None, f"zip archives are not accepted for {fmt}")
        from labeling.formats.archive import extract_zip

        workdir = tempfile.TemporaryDirectory(prefix="hazardnav_import_")
        base = Path(workdir.name) / "x"
        try:
            root = extract_zip(path, base)
            records = _guarded(reader, root, images, progress, opts)
        except ImportFormatError as e:
            workdir.cleanup()

            def shown(text: str) -> str:  # paths inside the archive, as 'data.zip!/a/b.json'
                return text.replace(str(base), f"{path.name}!")

            file = shown(str(e.file))
            raise ImportFormatError(file[:-1] if file.endswith("!") else file, e.field,
                                    shown(_message_of(e))) from None
        records._workdir = workdir  # keeps the extracted files alive with the records
        records.warnings = [w.replace(str(base), f"{path.name}!") for w in records.warnings]
    else:
        records = _guarded(reader, path, images, progress, opts)
        _check_files(records, path, images, follow_symlinks)
    _check_names(records)
    if class_map:
        rename_classes(records, class_map)
    return records


def _check_names(records: DatasetRecords) -> None:
    """Refuse names that are not UTF-8 (bytes Python keeps as lone surrogates): the store and
    the terminal would fail on them later, far from the file at fault."""
    for rec in records.images:
        for text in (rec.name, rec.file, rec.depth_file):
            if text is not None and printable(text) != str(text):
                raise ImportFormatError(printable(rec.file or rec.name), None,
                                        "file name is not valid UTF-8; rename the file")


def _check_files(records: DatasetRecords, path: Path, images: Path | None, follow: bool) -> None:
    """Refuse an image or depth file reached through a symbolic link whose target lies outside
    the dataset folder and the --images folder (a dataset that links to /etc or to another
    user's files should not be copied into the store without being asked)."""
    if follow:
        return
    base = path if path.is_dir() else path.parent
    roots = [Path(os.path.abspath(r)) for r in (base, images) if r is not None]
    real = [Path(os.path.realpath(r)) for r in roots]
    files = [f for rec in records.images for f in (rec.file, rec.depth_file)] + list(records.sources)
    for f in files:
        if f is not None:
            link = _link_out(Path(os.path.abspath(f)), roots, real)
            if link is not None:
                raise ImportFormatError(
                    printable(f), None, f"reached through the symbolic link {printable(link)} -> "
                    f"{printable(os.path.realpath(link))}, outside the dataset folder; refused "
                    "(pass --follow-symlinks to accept links)")


def _link_out(f: Path, roots: list[Path], real: list[Path]) -> Path | None:
    """The first symbolic link on `f`'s way up to a root (or to a folder above one) whose
    target is outside every root, or None. Links above the roots are the user's own setup."""
    stop = set(roots) | {p for r in roots for p in r.parents}
    for q in (f, *f.parents):
        if q in stop:
            return None
        if q.is_symlink():
            target = Path(os.path.realpath(q))
            if not any(target == r or r in target.parents for r in real):
                return q
    return None


def drop_unused_classes(records: DatasetRecords, known: list[str]) -> list[str]:
    """Take out of `records.classes` the names that no box uses and the store (`known`) lacks,
    returning them; a warning line in `records.warnings` says so. A class list (obj.names,
    data.yaml, COCO categories, labels.txt) often names classes the export has no box of;
    only the classes boxes use must be known or mapped (--map), or added (--add-classes, which
    adds the whole list, unused classes too)."""
    used = {b.class_name for im in records.images for b in im.boxes}
    have = set(known)
    dropped = [c for c in records.classes if c not in used and c not in have]
    if dropped:
        records.classes = [c for c in records.classes if c not in set(dropped)]
        records.warnings.append(f"skipped {len(dropped)} classes that no box uses (not in the store): "
                                + ", ".join(dropped))
    return dropped

def _message_of(e: ImportFormatError) -> str:
    prefix = f"{e.file}" + (f": field '{e.field}'" if e.field else "") + ": "
    text = str(e)
    return text[len(prefix):] if text.startswith(prefix) else text


def _guarded(reader, path: Path, images: Path | None, progress, opts: dict) -> DatasetRecords:
    try:
        with gc_paused():  # a big dataset is ~10^5 new objects (labeling/bulk.py)
            return reader(path, images, progress=progress, **opts)
    except ImportFormatError as e:
        if printable(e) == str(e):
            raise
        # a file name that is not UTF-8 in the message: shown as \xNN, so it can be printed
        raise ImportFormatError(printable(e.file), e.field, printable(_message_of(e))) from None
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError,
            RecursionError, UnicodeError) as e:  # last resort: a case our checks missed
        raise ImportFormatError(printable(path), None,
                                printable(f"malformed input ({type(e).__name__}: {e})")) from None


def rename_classes(records: DatasetRecords, mapping: dict[str, str]) -> None:
    """Rename classes in place (two old names may map onto one new name)."""
    records.classes = list(dict.fromkeys(mapping.get(c, c) for c in records.classes))
    for im in records.images:
        for b in im.boxes:
            b.class_name = mapping.get(b.class_name, b.class_name)


def write_dataset(fmt: str, records: DatasetRecords, out_dir: Path, *,
                  progress: Callable[[float], None] | None = None,
                  segments: bool | None = None) -> None:
    """Write records to `out_dir` in format `fmt` (coco, yolo, voc, labelme, cvat). `segments`
    (yolo only): polygon lines instead of boxes; None writes them when any box has a mask
    (labeling/formats/yolo.py)."""
    if segments is not None and fmt != "yolo":
        raise ImportFormatError(fmt, None, "segments is an option of the yolo export only "
                                "(the other formats write masks as they are)")
    if fmt == "coco":
        from labeling.formats.coco import write_coco as f
    elif fmt == "yolo":
        from labeling.formats.yolo import write_yolo as f
    elif fmt == "voc":
        from labeling.formats.voc import write_voc as f
    elif fmt == "labelme":
        from labeling.formats.labelme import write_labelme as f
    elif fmt == "cvat":
        from labeling.formats.cvat import write_cvat as f
    else:
        raise ImportFormatError(fmt, None, f"cannot export this format (known: {', '.join(WRITE_FORMATS)})")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with gc_paused():  # labeling/bulk.py
        if fmt == "yolo":
            from labeling.formats.yolo import write_yolo

            write_yolo(records, out_dir, progress=progress, segments=segments)
        else:
            f(records, out_dir, progress=progress)
