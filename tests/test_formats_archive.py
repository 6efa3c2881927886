"""Zip archives: COCO and YOLO datasets import from a .zip; entries that would escape the target
folder ('..', absolute paths, symlinks) are refused before anything is written."""

from __future__ import annotations

import json
import stat
import zipfile
from pathlib import Path

import pytest
from PIL import Image

from labeling.errors import ImportFormatError
from labeling.formats import read_dataset
from labeling.formats.archive import extract_zip


def _png(path: Path, w: int = 12, h: int = 8, c: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (w, h), (c, 2 * c, 3)).save(path)


def _zip_dir(src: Path, dest: Path, prefix: str = "") -> Path:
    with zipfile.ZipFile(dest, "w") as z:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                z.write(p, prefix + p.relative_to(src).as_posix())
    return dest


def test_coco_zip_imports(tmp_path: Path) -> None:
    d = tmp_path / "ds"
    _png(d / "images" / "train" / "a.png")
    (d / "annotations").mkdir(parents=True)
    (d / "annotations" / "instances_train.json").write_text(json.dumps({
        "images": [{"id": 1, "file_name": "a.png", "width": 12, "height": 8}],
        "categories": [{"id": 1, "name": "person"}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 4, 4]}]}))
    z = _zip_dir(d, tmp_path / "coco.zip", prefix="ds/")
    r = read_dataset("coco", z)
    assert [(im.name, len(im.boxes)) for im in r.images] == [("a.png", 1)]
    assert r.images[0].file.read_bytes() == (d / "images" / "train" / "a.png").read_bytes()


def test_yolo_zip_imports_into_store(tmp_path: Path, store) -> None:
    d = tmp_path / "y"
    _png(d / "images" / "val" / "a.png")
    (d / "labels" / "val").mkdir(parents=True)
    (d / "labels" / "val" / "a.txt").write_text("0 0.5 0.5 0.25 0.5\n")
    (d / "data.yaml").write_text("names: [person]\n")
    z = _zip_dir(d, tmp_path / "y.zip")
    s = store.import_records(read_dataset("yolo", z))
    assert s["images"] == 1 and s["boxes"] == 1
    b = store.boxes.of_image(store.images.find()[0]["id"])[0]
    assert (b["x1"], b["y1"], b["x2"], b["y2"]) == (4.5, 2, 7.5, 6)


def test_errors_inside_a_zip_name_the_entry(tmp_path: Path) -> None:
    d = tmp_path / "y"
    _png(d / "images" / "a.png")
    (d / "labels").mkdir()
    (d / "labels" / "a.txt").write_text("3 0.5 0.5 0.25 0.5\n")
    (d / "data.yaml").write_text("names: [person]\n")
    z = _zip_dir(d, tmp_path / "y.zip")
    with pytest.raises(ImportFormatError, match=r"^y\.zip!/labels/a\.txt: field 'line 1': class index 3"):
        read_dataset("yolo", z)


@pytest.mark.parametrize("evil", ["../evil.txt", "a/../../evil.txt", "ABSOLUTE",
                                  "C:/evil.txt", "..\\evil.txt"])
def test_escaping_entries_are_refused(tmp_path: Path, evil: str) -> None:
    absolute = tmp_path / "abs" / "evil_abs.txt"  # an absolute entry name, inside tmp_path
    evil = str(absolute) if evil == "ABSOLUTE" else evil
    z = tmp_path / "evil.zip"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("data.yaml", "names: [a]\n")
        info = zipfile.ZipInfo("ok.txt")
        zf.writestr(info, "fine")
        info = zipfile.ZipInfo(evil)
        info.filename = evil  # ZipInfo normalises some names; write exactly what an attacker would
        zf.writestr(info, "pwned")
    target = tmp_path / "out" / "inner"
    with pytest.raises(ImportFormatError, match="escapes the target folder"):
        extract_zip(z, target)
    assert not (tmp_path / "out" / "evil.txt").exists()
    assert not (tmp_path / "evil.txt").exists()
    assert not absolute.exists()
    assert not target.exists() or not any(target.iterdir())  # nothing written at all
    with pytest.raises(ImportFormatError, match="escapes"):
        read_dataset("yolo", z)


def test_symlink_entries_are_refused(tmp_path: Path) -> None:
    z = tmp_path / "link.zip"
    with zipfile.ZipFile(z, "w") as zf:
        info = zipfile.ZipInfo("images/a.png")
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(info, "/etc/passwd")
    with pytest.raises(ImportFormatError, match="symbolic link"):
        extract_zip(z, tmp_path / "out")


def test_not_a_zip(tmp_path: Path) -> None:
    from labeling.formats.archive import check_zip

    (tmp_path / "x.zip").write_bytes(b"PK\x03\x04 not really")
    with pytest.raises(ImportFormatError, match="not a readable zip"):
        check_zip(tmp_path / "x.zip")
