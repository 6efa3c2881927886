"""import_records' scanning path (labeling/store_import_scan.py): from MIN_ITEMS image files
whose records give their sizes, a helper process reads, hashes and writes the files while the
boxes are checked and written. It must store exactly what the in-process path stores and
raise the same (first) error, leaving nothing behind."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from labeling.errors import ValidationError
from labeling.media_copier import MIN_ITEMS, worth_it
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store
from labeling.store_import_scan import scannable

pytestmark = pytest.mark.skipif(not worth_it(MIN_ITEMS),
                                reason="one CPU: imports never start a helper process")

W, H = 16, 12


def _image(seed: int, ext: str = ".png", w: int = W, h: int = H) -> bytes:
    a = np.random.default_rng(seed).integers(0, 255, (h, w, 3), np.uint8)
    return cv2.imencode(ext, a)[1].tobytes()


def _records(folder: Path, n: int = MIN_ITEMS, sized: bool = True,
             stixels: bool = False) -> DatasetRecords:
    """n small image files on disk, two boxes each; sized=False: the records give no sizes,
    so the in-process path (files read first) imports them."""
    folder.mkdir(parents=True, exist_ok=True)
    imgs = []
    for k in range(n):
        f = folder / f"im{k:04d}.png"
        if not f.exists():
            f.write_bytes(_image(k))
        imgs.append(ImageRecord(
            name=f.name, width=W if sized else 0, height=H if sized else 0, file=f,
            boxes=[BoxRecord("person", 1, 1, 8, 9),
                   BoxRecord("staircase", 2.5, 3, 15, 11, occlusion="low" if k % 3 else "unknown")],
            split="val" if k % 5 == 0 else "train",
            stixels=[None if k % 2 else 10] if stixels else None))
    return DatasetRecords(classes=["person", "staircase"], images=imgs)


def _content(store: Store) -> tuple:
    """What an import stores, without times: image rows, box rows, stixels, media files."""
    images = [tuple(r) for r in store.db.execute(
        "SELECT id, sha256, file, name, width, height, split, n_boxes, n_pending FROM images "
        "ORDER BY id").fetchall()]
    boxes = [tuple(r) for r in store.db.execute(
        "SELECT b.image_id, c.name, x1, y1, x2, y2, source, score, occlusion, review, version "
        "FROM boxes b JOIN classes c ON c.id = b.class_id ORDER BY b.id").fetchall()]
    stix = [tuple(r) for r in store.db.execute(
        "SELECT image_id, stripe, row, source FROM stixels ORDER BY image_id, stripe").fetchall()]
    files = sorted(p.relative_to(store.media_dir).as_posix()
                   for p in store.media_dir.rglob("*") if p.is_file())
    return images, boxes, stix, files


def _two_stores(tmp_path: Path) -> tuple[Store, Store]:
    return Store.open(tmp_path / "scan" / "s.db"), Store.open(tmp_path / "plain" / "s.db")


def test_scanned_import_stores_what_the_in_process_path_stores(tmp_path: Path) -> None:
    scan, plain = _two_stores(tmp_path)
    try:
        recs = _records(tmp_path / "src", stixels=True)
        assert scannable(recs.images)
        assert not scannable(_records(tmp_path / "src", sized=False).images)
        a = scan.import_records(recs)
        b = plain.import_records(_records(tmp_path / "src", sized=False, stixels=True))
        assert a == b and a["images"] == MIN_ITEMS and a["boxes"] == 2 * MIN_ITEMS
        assert _content(scan) == _content(plain)
        for im in scan.images.find()[:50]:  # each stored file holds its source's bytes
            assert Path(im["path"]).read_bytes() == (tmp_path / "src" / im["name"]).read_bytes()
        assert scan.info()["tables"] == plain.info()["tables"]
    finally:
        scan.close()
        plain.close()


def test_duplicates_and_stored_images_take_the_general_row_code(tmp_path: Path) -> None:
    """Same bytes twice in the import, and images already stored: the provisional box rows
    are rolled back and the rows come out as on the in-process path."""
    src = tmp_path / "src"
    recs = _records(src)
    (src / "im0020.png").write_bytes((src / "im0010.png").read_bytes())  # a duplicate
    scan, plain = _two_stores(tmp_path)
    try:
        for store, sized in ((scan, True), (plain, False)):
            store.import_records(DatasetRecords(classes=recs.classes,
                                                images=_records(src, 5, sized=sized).images))
        a = scan.import_records(recs)
        b = plain.import_records(_records(src, sized=False))
        assert a == b
        assert a["images"] == MIN_ITEMS - 5 - 1 and a["images_existing"] == 5
        assert a["boxes"] == 2 * (MIN_ITEMS - 5) and a["boxes_skipped"] == 2 * 5
        assert _content(scan) == _content(plain)
        assert scan.import_records(recs)["images"] == 0  # again: a no-op
        assert _content(scan) == _content(plain)
    finally:
        scan.close()
        plain.close()


def test_an_image_without_a_header_size_is_decoded(tmp_path: Path) -> None:
    """BMP (no size in our header reader): the store decodes it to check the size."""
    recs = _records(tmp_path / "src")
    bmp = tmp_path / "src" / "odd.bmp"
    bmp.write_bytes(_image(7, ".bmp"))
    recs.images[300].file = bmp
    store = Store.open(tmp_path / "db" / "s.db")
    try:
        store.import_records(recs)
        row = store.db.execute("SELECT file, width, height FROM images WHERE name = ?",
                               (recs.images[300].name,)).fetchone()
        assert row[0].endswith(".bmp") and (row[1], row[2]) == (W, H)
    finally:
        store.close()


def _error_of(store_dir: Path, recs: DatasetRecords) -> str:
    """The error an import of recs raises, checking it changed nothing."""
    store = Store.open(store_dir / "s.db")
    try:
        before = store.info()["tables"]
        with pytest.raises(ValidationError) as e:
            store.import_records(recs)
        assert store.info()["tables"] == before
        assert not [p for p in store.media_dir.rglob("*") if p.is_file()]
        return str(e.value)
    finally:
        store.close()


@pytest.mark.parametrize("bad", [
    # (index, what is wrong); the first in record order must be the one raised
    [(700, "missing"), (300, "box")],
    [(300, "missing"), (700, "box")],
    [(400, "size"), (400, "box")],
    [(400, "missing"), (400, "box")],
    [(500, "not_image"), (600, "size")],
    [(650, "box"), (600, "size")],
])
def test_the_first_error_in_record_order_is_raised_and_nothing_is_left(
        tmp_path: Path, bad: list[tuple[int, str]]) -> None:
    src = tmp_path / "src"
    scanned = _records(src)
    in_process = _records(src, MIN_ITEMS - 1)  # one file fewer: no helper, files read first
    assert scannable(scanned.images) and not scannable(in_process.images)
    for recs in (scanned, in_process):
        for k, kind in bad:
            rec = recs.images[k]
            if kind == "missing":
                rec.file = src / "gone.png"
            elif kind == "box":
                rec.boxes.append(BoxRecord("person", 30, 1, 40, 5))  # x2 = 40 > width 16
            elif kind == "size":
                rec.file = src / "wide.png"
                rec.file.write_bytes(_image(1, w=W + 4))
            elif kind == "not_image":
                rec.file = src / "notes.png"
                rec.file.write_bytes(b"plain text, not a picture")
    first = min(bad)[0]
    message = _error_of(tmp_path / "a", scanned)
    assert f"'im{first:04d}.png'" in message
    # the in-process path (files read first) raises the very same error
    assert _error_of(tmp_path / "b", in_process) == message


def test_helper_files_are_removed_when_the_rows_fail(tmp_path: Path) -> None:
    store = Store.open(tmp_path / "db" / "s.db")
    try:
        store.db.execute("CREATE TRIGGER no_more BEFORE INSERT ON boxes "
                         "WHEN NEW.image_id = 900 BEGIN SELECT RAISE(ABORT, 'refused'); END")
        with pytest.raises(Exception, match="refused"):
            store.import_records(_records(tmp_path / "src"))
        assert store.info()["tables"]["images"] == 0
        assert not [p for p in store.media_dir.rglob("*") if p.is_file()]
    finally:
        store.close()


def test_progress_is_reported_per_record(tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    store = Store.open(tmp_path / "db" / "s.db")
    try:
        store.import_records(_records(tmp_path / "src"), progress=lambda d, t: seen.append((d, t)))
    finally:
        store.close()
    assert seen[0] == (1, MIN_ITEMS) and seen[-1] == (MIN_ITEMS, MIN_ITEMS)
    assert len(seen) == MIN_ITEMS and os.cpu_count()


def test_the_media_folder_asks_to_spread_its_subfolders(tmp_path: Path) -> None:
    """Store.open sets ext4's top-directory flag on the media folder where the file system
    has it (see media_worker.spread_subfolders); elsewhere it is a no-op, never an error."""
    import array
    import fcntl

    from labeling.media_worker import spread_subfolders

    store = Store.open(tmp_path / "s.db")
    try:
        supported = spread_subfolders(os.fspath(store.media_dir))  # idempotent
        if supported:
            fd = os.open(store.media_dir, os.O_RDONLY)
            try:
                flags = array.array("l", [0])
                fcntl.ioctl(fd, 0x80086601, flags, True)
            finally:
                os.close(fd)
            assert flags[0] & 0x00020000
    finally:
        store.close()
    (tmp_path / "plain.txt").write_text("x")
    assert spread_subfolders(os.fspath(tmp_path / "plain.txt")) in (True, False)
    assert spread_subfolders(os.fspath(tmp_path / "missing")) is False
