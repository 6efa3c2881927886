"""Dataset formats: files <-> DatasetRecords. No SQL here; the store turns records into rows.

`read_dataset(fmt, path, images=None, progress=None, **opts)` and
`write_dataset(fmt, records, out_dir, progress=None)` are the two entry points the CLI and the
import/export job kinds call. Every malformed input raises `ImportFormatError` naming the file
and the field.
"""

from __future__ import annotations

import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

from labeling.bulk import gc_paused
from labeling.errors import ImportFormatError
from labeling.records import DatasetRecords

READ_FORMATS = ("coco", "yolo", "voc", "labelme", "rgbd", "cvat")
WRITE_FORMATS = ("coco", "yolo", "voc", "labelme")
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
                 **opts) -> DatasetRecords:
    """Read a dataset in format `fmt` from a file, folder or .zip archive.

    `class_map` renames classes on the way in ({"Stairs": "staircase"}). When `path` is a zip,
    it is extracted (safely) into a temporary folder that lives as long as the returned records
    (`records._workdir`), since the image records point into it.
    """
    path = Path(path)
    reader = _reader(fmt)
    if not path.exists():
        raise ImportFormatError(path, None, "no such file or folder")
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
    else:
        records = _guarded(reader, path, images, progress, opts)
    if class_map:
        rename_classes(records, class_map)
    return records


def _message_of(e: ImportFormatError) -> str:
    prefix = f"{e.file}" + (f": field '{e.field}'" if e.field else "") + ": "
    text = str(e)
    return text[len(prefix):] if text.startswith(prefix) else text


def _guarded(reader, path: Path, images: Path | None, progress, opts: dict) -> DatasetRecords:
    try:
        with gc_paused():  # a big dataset is ~10^5 new objects (labeling/bulk.py)
            return reader(path, images, progress=progress, **opts)
    except ImportFormatError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError,
            RecursionError, UnicodeError) as e:  # last resort: a case our checks missed
        raise ImportFormatError(path, None, f"malformed input ({type(e).__name__}: {e})") from None


def rename_classes(records: DatasetRecords, mapping: dict[str, str]) -> None:
    """Rename classes in place (two old names may map onto one new name)."""
    records.classes = list(dict.fromkeys(mapping.get(c, c) for c in records.classes))
    for im in records.images:
        for b in im.boxes:
            b.class_name = mapping.get(b.class_name, b.class_name)


def write_dataset(fmt: str, records: DatasetRecords, out_dir: Path, *,
                  progress: Callable[[float], None] | None = None) -> None:
    """Write records to `out_dir` in format `fmt` (coco, yolo, voc, labelme)."""
    if fmt == "coco":
        from labeling.formats.coco import write_coco as f
    elif fmt == "yolo":
        from labeling.formats.yolo import write_yolo as f
    elif fmt == "voc":
        from labeling.formats.voc import write_voc as f
    elif fmt == "labelme":
        from labeling.formats.labelme import write_labelme as f
    else:
        raise ImportFormatError(fmt, None, f"cannot export this format (known: {', '.join(WRITE_FORMATS)})")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with gc_paused():  # labeling/bulk.py
        f(records, out_dir, progress=progress)
