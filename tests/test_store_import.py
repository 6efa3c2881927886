"""import_records / export_records: one transaction, nothing left behind on error."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from labeling.errors import StoreError, UnknownClasses, ValidationError
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store


def _png(seed: int, w: int = 40, h: int = 30) -> bytes:
    a = np.random.default_rng(seed).integers(0, 255, (h, w, 3), np.uint8)
    return cv2.imencode(".png", a)[1].tobytes()


def _records(n: int = 20, boxes: int = 3, bad_at: int | None = None) -> DatasetRecords:
    imgs = []
    for k in range(n):
        bx = [BoxRecord("person" if j % 2 else "staircase", 1 + j, 2, 10 + j, 20,
                        occlusion="medium") for j in range(boxes)]
        if k == bad_at:
            bx.append(BoxRecord("person", 30, 5, 45, 10))  # x2 = 45 > width 40
        imgs.append(ImageRecord(name=f"im{k:03d}.png", width=40, height=30, data=_png(k),
                                boxes=bx, split="val" if k % 4 == 0 else "train"))
    return DatasetRecords(classes=["person", "staircase"], images=imgs)


def _snapshot(store: Store) -> tuple:
    files = sorted(p.relative_to(store.media_dir).as_posix()
                   for p in store.media_dir.rglob("*") if p.is_file())
    return store.info()["tables"], files


def test_import_counts_and_content(store: Store) -> None:
    counts = store.import_records(_records())
    assert counts["images"] == 20 and counts["boxes"] == 60
    assert store.images.count(split="val") == 5
    first = store.images.next()
    assert first["name"] == "im000.png"
    bs = store.boxes.of_image(first["id"])
    assert [b["class_name"] for b in bs] == ["staircase", "person", "staircase"]
    assert bs[0]["occlusion"] == "medium"
    assert (bs[1]["x1"], bs[1]["y1"], bs[1]["x2"], bs[1]["y2"]) == (2, 2, 11, 20)


def test_reimport_is_a_no_op(store: Store) -> None:
    store.import_records(_records(5))
    before = _snapshot(store)
    counts = store.import_records(_records(5))
    assert counts["images"] == 0 and counts["images_existing"] == 5
    assert counts["boxes"] == 0 and counts["boxes_skipped"] == 15
    assert _snapshot(store) == before


def test_bad_box_in_the_middle_changes_nothing(store: Store) -> None:
    store.import_records(_records(3))
    before = _snapshot(store)
    with pytest.raises(ValidationError) as e:
        store.import_records(_records(30, bad_at=17))
    msg = str(e.value)
    assert "im017.png" in msg and "box #3" in msg and "outside" in msg
    assert _snapshot(store) == before


def test_unknown_classes_listed_or_added(store: Store) -> None:
    recs = _records(2)
    recs.images[1].boxes.append(BoxRecord("trolley", 1, 1, 5, 5))
    recs.classes.append("bin")
    before = _snapshot(store)
    with pytest.raises(UnknownClasses) as e:
        store.import_records(recs)
    assert "'trolley'" in str(e.value) and "'bin'" in str(e.value)
    assert _snapshot(store) == before
    counts = store.import_records(recs, add_classes=True)
    assert set(counts["classes_added"]) == {"trolley", "bin"}
    assert store.info()["boxes_per_class"]["trolley"] == 1


def test_failure_after_media_written_removes_new_files(store: Store) -> None:
    """A database error after media files were written (duplicate id forced by a trigger)
    must remove those files again."""
    store.import_records(_records(2))
    before = _snapshot(store)
    store.db.execute("CREATE TRIGGER no_more BEFORE INSERT ON boxes "
                     "WHEN NEW.x1 = 3 BEGIN SELECT RAISE(ABORT, 'refused'); END")
    with pytest.raises(Exception, match="refused"):
        store.import_records(_records(6))
    assert _snapshot(store) == before


def test_missing_file_and_size_mismatch_named(store: Store, tmp_path: Path) -> None:
    r = DatasetRecords(images=[ImageRecord(name="gone.jpg", width=40, height=30,
                                           file=tmp_path / "gone.jpg")])
    with pytest.raises(ValidationError, match="gone.jpg"):
        store.import_records(r)
    r = DatasetRecords(images=[ImageRecord(name="big.png", width=400, height=300,
                                           data=_png(1))])
    with pytest.raises(ValidationError, match="400x300.*40x30"):
        store.import_records(r)
    r = DatasetRecords(images=[ImageRecord(name="s.png", width=40, height=30, data=_png(1),
                                           split="dev")])
    with pytest.raises(ValidationError, match="'dev'"):
        store.import_records(r)
    assert store.images.count() == 0


def test_rgbd_fields_round_trip_through_export(store: Store, tmp_path: Path) -> None:
    depth = (np.arange(30 * 40, dtype=np.uint16).reshape(30, 40) * 5)
    dpath = tmp_path / "d.png"
    cv2.imwrite(str(dpath), depth)
    src = tmp_path / "c.png"
    src.write_bytes(_png(9))
    intr = {"fx": 50.0, "fy": 50.0, "cx": 20.0, "cy": 15.0, "width": 40, "height": 30,
            "distortion": []}
    recs = DatasetRecords(classes=["person"], images=[ImageRecord(
        name="c.png", width=40, height=30, file=src, depth_file=dpath, depth_scale=5000.0,
        intrinsics=intr, capture_time=3.25, pose=(1.0, -2.0, 0.25), source="bag",
        stixels=[None, 29], boxes=[BoxRecord("person", 1, 1, 9, 9, occlusion="low")])])
    store.import_records(recs)
    out = store.export_records()
    assert out.classes == store.classes.names()
    (im,) = out.images
    assert im.file.read_bytes() == src.read_bytes()
    assert im.file.is_relative_to(store.media_dir)
    np.testing.assert_array_equal(cv2.imread(str(im.depth_file), cv2.IMREAD_ANYDEPTH), depth)
    assert (im.depth_scale, im.intrinsics, im.capture_time, im.pose, im.source) == (
        5000.0, intr, 3.25, (1.0, -2.0, 0.25), "bag")
    assert im.stixels == [None, 29]
    assert [(b.class_name, b.x1, b.y2, b.occlusion) for b in im.boxes] == [
        ("person", 1, 9, "low")]
    # Into a second store: same rows.
    other = Store.memory()
    other.import_records(out)
    assert other.info()["tables"] == store.info()["tables"]
    other.close()


def test_export_split_filter(store: Store) -> None:
    store.import_records(_records(8))
    assert len(store.export_records(split="val").images) == 2
    assert len(store.export_records().images) == 8


def _counters_consistent(store: Store) -> bool:
    bad = store.db.execute(
        "SELECT COUNT(*) FROM images i WHERE n_boxes != (SELECT COUNT(*) FROM boxes b WHERE "
        "b.image_id = i.id) OR n_pending != (SELECT COUNT(*) FROM boxes b WHERE b.image_id = "
        "i.id AND b.review = 'unreviewed' AND b.source LIKE 'model:%')").fetchone()[0]
    return bad == 0


def test_filter_counters_follow_bulk_and_single_writes(store: Store) -> None:
    recs = _records(6)
    recs.images[2].boxes.append(BoxRecord("person", 1, 1, 5, 5, source="model:7", score=0.3))
    store.import_records(recs)
    assert _counters_consistent(store)
    assert store.images.count(needs_review=True) == 1
    img = store.images.next(needs_review=True)
    more = _records(8)  # 6 existing images (boxes skipped) + 2 new
    more.images[0].boxes.append(BoxRecord("person", 2, 2, 9, 9, source="model:7", score=0.8))
    store.import_records(more)
    assert _counters_consistent(store)
    assert store.images.count(needs_review=True) == 2
    for b in store.boxes.of_image(img["id"], source="model"):
        store.boxes.update(b["id"], b["version"], review="rejected")
    first = store.images.next()
    for b in store.boxes.of_image(first["id"]):
        store.boxes.delete(b["id"], b["version"])
    store.classes.merge("staircase", "person")
    store.boxes.add(first["id"] + 1, "person", 1, 1, 3, 3, source="model:2")  # trigger is back
    assert _counters_consistent(store)
    assert store.images.next(unlabeled=True)["id"] == first["id"]


def test_two_processes_write_the_same_file(tmp_path: Path) -> None:
    import subprocess
    import sys

    p = tmp_path / "mp.db"
    s = Store.open(p)
    iid = s.images.add(np.zeros((50, 50, 3), np.uint8))
    code = ("import sys; from labeling.store import Store; s = Store.open(sys.argv[1]); "
            "[s.boxes.update(s.boxes.add(int(sys.argv[2]), 'person', 1, 1, 2 + k % 40, 3), 1, "
            "review='accepted') for k in range(60)]; s.close()")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(p), str(iid)],
                              cwd=Path(__file__).resolve().parents[1]) for _ in range(2)]
    assert [pr.wait(timeout=120) for pr in procs] == [0, 0]
    assert len(s.boxes.of_image(iid)) == 120
    assert _counters_consistent(s)
    s.close()


def test_media_write_failure_leaves_nothing(store: Store) -> None:
    """A real file-system failure while writing media (a plain file sits where one image's
    folder must go) rolls back the rows and removes the files already written."""
    import hashlib

    recs = _records(12)
    blocker = store.media_dir / hashlib.sha256(recs.images[7].data).hexdigest()[:2]
    blocker.write_bytes(b"in the way")
    before = _snapshot(store)
    with pytest.raises(StoreError, match="cannot write media file"):
        store.import_records(recs)
    assert _snapshot(store) == before
    blocker.unlink()
    assert store.import_records(recs)["images"] == 12


def _schema(store: Store) -> list:
    return store.db.execute("SELECT type, name, sql FROM sqlite_master ORDER BY name").fetchall()


def test_big_import_rebuilds_box_indexes_inside_its_transaction(store: Store) -> None:
    """Bulk box inserts into an almost empty table drop and re-create the box indexes: after
    a good import and after one that fails midway the schema is exactly as before."""
    schema = _schema(store)
    recs = _records(240, boxes=25)  # 6,000 boxes: above the rebuild threshold
    store.import_records(recs)
    assert _schema(store) == schema
    assert store.info()["tables"]["boxes"] == 6000
    plan = store.db.execute("EXPLAIN QUERY PLAN SELECT id FROM boxes WHERE class_id = 1 "
                            "AND image_id > 5").fetchall()
    assert "idx_boxes_class" in str(plan)

    fresh = Store.memory()
    try:
        before = _snapshot(fresh)
        schema = _schema(fresh)
        fresh.db.execute("CREATE TRIGGER no_more BEFORE INSERT ON boxes "
                         "WHEN NEW.image_id = 200 BEGIN SELECT RAISE(ABORT, 'refused'); END")
        with pytest.raises(Exception, match="refused"):
            fresh.import_records(recs)
        fresh.db.execute("DROP TRIGGER no_more")
        assert _snapshot(fresh) == before and _schema(fresh) == schema
    finally:
        fresh.close()


def test_truncated_leftover_media_file_is_replaced(store: Store) -> None:
    """A file left at an image's content address by a crash mid-write (truncated, no row
    names it) is not trusted: the import writes the right bytes. A complete file already in
    place is kept, and a failed import does not remove it (it was there before)."""
    import hashlib

    recs = _records(6)
    data = [im.data for im in recs.images]
    addr = [store.media.rel_path(hashlib.sha256(d).hexdigest(), ".png") for d in data]
    (store.media_dir / addr[2]).parent.mkdir(parents=True, exist_ok=True)
    (store.media_dir / addr[2]).write_bytes(data[2][: len(data[2]) // 2])  # crash leftover
    (store.media_dir / addr[4]).parent.mkdir(parents=True, exist_ok=True)
    (store.media_dir / addr[4]).write_bytes(data[4])  # complete, unreferenced
    with pytest.raises(ValidationError):
        store.import_records(_records(6, bad_at=5))
    assert (store.media_dir / addr[4]).read_bytes() == data[4]
    assert not (store.media_dir / addr[0]).exists()
    store.import_records(recs)
    for k, d in enumerate(data):
        iid = store.images.by_sha(hashlib.sha256(d).hexdigest())["id"]
        assert Path(store.images.get(iid)["path"]).read_bytes() == d, k
    assert not list(store.media_dir.rglob(".tmp-*"))


def _foreign_keys_enforced(store: Store) -> bool:
    import sqlite3

    try:
        with store.atomic():
            store.core.conn.execute("INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, created, "
                                "updated) VALUES (999999, 1, 0, 0, 1, 1, 0, 0)")
            raise AssertionError("rolled back below")
    except sqlite3.IntegrityError:
        return True
    except AssertionError:
        return False


def test_foreign_keys_are_back_on_after_an_import_or_a_failed_one(store: Store) -> None:
    """import_records turns SQLite's foreign-key checks off for its own bulk write only."""
    assert _foreign_keys_enforced(store)
    store.import_records(_records(5))
    assert _foreign_keys_enforced(store)
    with pytest.raises(ValidationError):
        store.import_records(_records(5, bad_at=2))
    assert _foreign_keys_enforced(store)
    with pytest.raises(UnknownClasses):
        store.import_records(DatasetRecords(classes=["zebra"], images=[]))
    assert _foreign_keys_enforced(store)
    store.db.execute("CREATE TRIGGER no_more BEFORE INSERT ON boxes "
                     "WHEN NEW.x1 = 3 BEGIN SELECT RAISE(ABORT, 'refused'); END")
    with pytest.raises(Exception, match="refused"):  # fails inside the write itself
        store.import_records(_records(6))
    assert _foreign_keys_enforced(store)


def _file_records(folder: Path, n: int, sized: bool = True) -> DatasetRecords:
    """n distinct small PNG files on disk, two boxes each (records that point at files).
    sized=False: the records do not give the images' sizes (as labelme or VOC files may not),
    so the store reads every file before checking boxes (the in-process path)."""
    folder.mkdir(parents=True, exist_ok=True)
    imgs = []
    for k in range(n):
        f = folder / f"im{k:04d}.png"
        f.write_bytes(_png(k, 16, 12))
        imgs.append(ImageRecord(name=f.name, width=16 if sized else 0,
                                height=12 if sized else 0, file=f,
                                boxes=[BoxRecord("person", 1, 1, 8, 9), BoxRecord("staircase", 2, 3, 15, 11)]))
    return DatasetRecords(classes=["person", "staircase"], images=imgs)


def test_many_media_files_written_by_the_helper_process(store: Store, tmp_path: Path) -> None:
    """From MIN_ITEMS files on, a helper process writes the media files while the rows go in:
    every stored file holds its source's bytes under its sha256, and importing again is a no-op."""
    import hashlib

    from labeling.media_copier import MIN_ITEMS, worth_it

    recs = _file_records(tmp_path / "src", MIN_ITEMS)
    assert worth_it(MIN_ITEMS) or (os.cpu_count() or 1) == 1
    counts = store.import_records(recs)
    assert counts["images"] == MIN_ITEMS and counts["boxes"] == 2 * MIN_ITEMS
    for im in store.images.find():
        data = Path(im["path"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == im["sha256"]
        assert data == (tmp_path / "src" / im["name"]).read_bytes()
    before = _snapshot(store)
    again = store.import_records(recs)
    assert again["images"] == 0 and again["images_existing"] == MIN_ITEMS
    assert _snapshot(store) == before


def test_helper_written_files_are_removed_when_the_rows_fail(store: Store, tmp_path: Path) -> None:
    from labeling.media_copier import MIN_ITEMS

    recs = _file_records(tmp_path / "src", MIN_ITEMS)
    before = _snapshot(store)
    store.db.execute("CREATE TRIGGER no_more BEFORE INSERT ON boxes "
                     "WHEN NEW.image_id = 900 BEGIN SELECT RAISE(ABORT, 'refused'); END")
    with pytest.raises(Exception, match="refused"):
        store.import_records(recs)
    assert _snapshot(store) == before


def test_a_source_changed_during_the_import_is_refused(store: Store, tmp_path: Path,
                                                        monkeypatch) -> None:
    """In-process path, past the memory budget: the helper reads sources again, and one whose
    bytes changed since they were checked is refused by name, and nothing is left behind."""
    import labeling.store_records as store_records
    from labeling.media_copier import MIN_ITEMS

    monkeypatch.setattr(store_records, "_KEEP_BYTES", 0)  # keep no bytes: re-read every file
    recs = _file_records(tmp_path / "src", MIN_ITEMS, sized=False)
    victim = tmp_path / "src" / "im0500.png"
    before = _snapshot(store)

    def progress(done: int, total: int) -> None:
        if done == total:  # after every file was read and checked, before any is written
            victim.write_bytes(_png(99_999, 16, 12))

    with pytest.raises(ValidationError, match=r"im0500\.png.*changed during the import"):
        store.import_records(recs, progress=progress)
    assert _snapshot(store) == before
