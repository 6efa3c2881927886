"""Instance masks in the store: the schema step that adds them (old stores upgrade), boxes and
detections carrying "mask", the box kept at the mask's extent, clearing, signatures, and the
bulk paths (add_rows, import_records in both its paths, export_records)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from labeling import schema
from labeling.errors import ValidationError
from labeling.masks import CLEAR, from_bitmap, to_bitmap
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store

SQ = {"polygons": [[10.0, 10.0, 30.0, 10.0, 30.0, 20.0, 10.0, 20.0]]}


def _img(store: Store, w: int = 64, h: int = 48, v: int = 0) -> int:
    a = np.zeros((h, w, 3), np.uint8)
    a[0, 0, 0] = v
    return store.images.add(a)


def test_old_store_opens_and_gains_mask_columns(tmp_path: Path) -> None:
    p = tmp_path / "old.db"
    conn = sqlite3.connect(p, isolation_level=None)
    assert schema.migrate(conn, p, schema.MIGRATIONS[:1]) == 1  # the store as version 1 made it
    conn.execute("INSERT INTO images (sha256, file, width, height, created) "
                 "VALUES ('x', 'x.png', 64, 48, 0)")
    conn.execute("INSERT INTO boxes (image_id, class_id, x1, y1, x2, y2, created, updated) "
                 "VALUES (1, 1, 1, 2, 3, 4, 0, 0)")
    conn.close()
    s = Store.open(p)
    assert s.schema_version == schema.SCHEMA_VERSION >= 2
    for t in ("boxes", "detections"):
        assert "mask" in [r[1] for r in s.db.execute(f"PRAGMA table_info({t})")]
    (b,) = s.boxes.of_image(1)
    assert b["mask"] is None and (b["x1"], b["y2"]) == (1, 4)
    b = s.boxes.update(b["id"], b["version"], mask=SQ)
    assert b["mask"] == SQ and (b["x1"], b["y1"], b["x2"], b["y2"]) == (10, 10, 30, 20)
    s.close()


def test_add_with_mask_takes_its_extent_unless_the_box_is_given(store: Store) -> None:
    iid = _img(store)
    a = store.boxes.add(iid, "person", mask=SQ)
    got = store.boxes.get(a)
    assert (got["x1"], got["y1"], got["x2"], got["y2"]) == (10, 10, 30, 20)
    assert got["mask"] == SQ
    b = store.boxes.add(iid, "person", 5, 5, 40, 40, mask=SQ)
    assert store.boxes.get(b)["x2"] == 40 and store.boxes.get(b)["mask"] == SQ
    bm = np.zeros((48, 64), bool)
    bm[3:9, 20:25] = True
    c = store.boxes.add(iid, "person", mask=from_bitmap(bm))
    got = store.boxes.get(c)
    assert (got["x1"], got["y1"], got["x2"], got["y2"]) == (20, 3, 25, 9)
    assert (to_bitmap(got["mask"], 48, 64) == bm).all()
    assert [x["mask"] is not None for x in store.boxes.of_image(iid)] == [True] * 3
    assert store.boxes.for_images([iid])[iid][0]["mask"] == SQ
    plain = store.boxes.add(iid, "person", 1, 1, 2, 2)
    assert store.boxes.get(plain)["mask"] is None


@pytest.mark.parametrize(("mask", "match"), [
    ({"rle": {"size": [10, 10], "counts": "PPYo0"}}, "RLE size"),
    ({"polygons": [[1, 2, 3, 4]]}, "at least 3"),
    ({"shape": 1}, "expected"),
    ({"rle": from_bitmap(np.zeros((48, 64), bool))["rle"]}, "empty"),
])
def test_bad_masks_are_refused_naming_the_box(store: Store, mask: dict, match: str) -> None:
    iid = _img(store)
    with pytest.raises(ValidationError, match=match) as e:
        store.boxes.add(iid, "person", mask=mask)
    assert f"image {iid}" in str(e.value)
    assert store.boxes.of_image(iid) == []


def test_add_needs_coordinates_or_a_mask(store: Store) -> None:
    iid = _img(store)
    with pytest.raises(ValidationError, match="x1, y1, x2, y2"):
        store.boxes.add(iid, "person")
    with pytest.raises(ValidationError, match="x1, y1, x2, y2"):
        store.boxes.add(iid, "person", 1, 2, mask=SQ)


def test_update_mask_leave_clear_and_signature(store: Store) -> None:
    iid = _img(store)
    bid = store.boxes.add(iid, "person", 1, 1, 5, 5)
    sig = store.boxes.signature(iid)
    b = store.boxes.update(bid, 1, mask=SQ)
    assert b["mask"] == SQ and (b["x1"], b["x2"]) == (10, 30) and b["version"] == 2
    assert store.boxes.signature(iid) != sig
    sig = store.boxes.signature(iid)
    b = store.boxes.update(bid, 2, class_name="furniture", mask=None)  # None: leave it
    assert b["mask"] == SQ and b["class_name"] == "furniture"
    assert store.boxes.signature(iid) != sig
    b = store.boxes.update(bid, 3, x1=0, mask={"polygons": [[0, 0, 8, 0, 8, 8]]})
    assert b["x1"] == 0 and b["x2"] == 30  # the caller's coordinate wins; the others stay
    b = store.boxes.update(bid, 4, mask=CLEAR)
    assert b["mask"] is None and b["x2"] == 30
    with pytest.raises(ValidationError, match="RLE size"):
        store.boxes.update(bid, 5, mask={"rle": {"size": [1, 1], "counts": "01"}})
    assert store.boxes.get(bid)["version"] == 5


def test_detections_carry_masks(store: Store) -> None:
    iid = _img(store)
    run = store.runs.add(None, "detect")
    bm = np.zeros((48, 64), bool)
    bm[5:10, 5:10] = True
    store.detections.add(run, iid, [
        {"class_name": "person", "x1": 5, "y1": 5, "x2": 10, "y2": 10, "score": 0.9,
         "mask": from_bitmap(bm)},
        {"class_name": "person", "x1": 1, "y1": 1, "x2": 3, "y2": 3, "score": 0.5}])
    a, b = store.detections.of_run(run)
    assert (to_bitmap(a["mask"], 48, 64) == bm).all() and b["mask"] is None
    assert store.detections.get(a["id"])["mask"] == a["mask"]
    with pytest.raises(ValidationError, match="RLE size"):
        store.detections.add(run, iid, [{"class_name": "person", "x1": 1, "y1": 1, "x2": 3,
                                         "y2": 3, "mask": from_bitmap(np.ones((4, 4), bool))}])


def test_add_rows_carries_and_checks_masks(store: Store) -> None:
    iid = _img(store)
    cid = store.classes.resolve("person")
    store.boxes.add_rows([
        {"image_id": iid, "class_id": cid, "x1": 10.0, "y1": 10.0, "x2": 30.0, "y2": 20.0,
         "mask": SQ},
        {"image_id": iid, "class_id": cid, "x1": 1.0, "y1": 1.0, "x2": 2.0, "y2": 2.0}])
    assert [b["mask"] for b in store.boxes.of_image(iid)] == [SQ, None]
    assert store.images.get(iid)["n_boxes"] == 2
    with pytest.raises(ValidationError, match="row #0 mask"):
        store.boxes.add_rows([{"image_id": iid, "class_id": cid, "x1": 1.0, "y1": 1.0,
                               "x2": 2.0, "y2": 2.0, "mask": {"polygons": [[1, 2]]}}])
    assert len(store.boxes.of_image(iid)) == 2


def _records(tmp_path: Path, n: int) -> DatasetRecords:
    from PIL import Image

    recs = DatasetRecords(classes=["person"])
    bm = np.zeros((48, 64), bool)
    bm[2:7, 3:9] = True
    for k in range(n):
        f = tmp_path / f"im{k}.png"
        a = np.zeros((48, 64, 3), np.uint8)
        a[0, 0] = k % 250
        a[0, 1] = k // 250
        Image.fromarray(a).save(f)
        recs.images.append(ImageRecord(name=f.name, width=64, height=48, file=f, boxes=[
            BoxRecord("person", 10.0, 10.0, 30.0, 20.0, mask=SQ),
            BoxRecord("person", 3.0, 2.0, 9.0, 7.0, mask=from_bitmap(bm)),
            BoxRecord("person", 40.0, 1.0, 50.0, 5.0)]))
    return recs


@pytest.mark.parametrize("n", [2, 40])  # in process, and the many-files (scanning) path
def test_import_export_records_keep_masks(tmp_path: Path, n: int,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from labeling import media_copier, store_import_scan

    if n > 2:
        if not media_copier.worth_it(media_copier.MIN_ITEMS):
            pytest.skip("the scanning path needs a second core")
        monkeypatch.setattr(media_copier, "MIN_ITEMS", 20)
        assert store_import_scan.scannable(_records(tmp_path, n).images)
    s = Store.open(tmp_path / "s.db")
    recs = _records(tmp_path, n)
    counts = s.import_records(recs)
    assert counts["boxes"] == 3 * n
    out = s.export_records()
    assert len(out.images) == n
    for im in out.images:
        a, b, c = im.boxes
        assert a.mask == SQ and c.mask is None
        assert b.mask == recs.images[0].boxes[1].mask
    assert s.import_records(recs)["boxes"] == 0  # again: a no-op
    s.close()


def test_import_refuses_a_bad_mask_and_writes_nothing(tmp_path: Path) -> None:
    s = Store.open(tmp_path / "s.db")
    recs = _records(tmp_path, 2)
    recs.images[1].boxes[0].mask = {"rle": {"size": [3, 3], "counts": "03"}}
    with pytest.raises(ValidationError, match=r"im1\.png.*box #0.*RLE size"):
        s.import_records(recs)
    assert s.db.execute("SELECT COUNT(*) FROM images").fetchone()[0] == 0
    assert s.db.execute("SELECT COUNT(*) FROM boxes").fetchone()[0] == 0
    s.close()


def test_import_stores_masks_in_checked_form(tmp_path: Path) -> None:
    """The bulk path stores a mask already in checked form as it is, and checks any other:
    ints become floats, rings past the border are clipped, NaN is refused."""
    s = Store.open(tmp_path / "s.db")
    recs = _records(tmp_path, 1)
    b = recs.images[0].boxes
    b[0].mask = {"polygons": [[10, 10, 30, 10, 30, 20]]}
    b[1].mask = {"polygons": [[-2.0, 3.0, 70.0, 3.0, 9.0, 50.0]]}
    s.import_records(recs)
    (im,) = s.export_records().images
    assert im.boxes[0].mask == {"polygons": [[10.0, 10.0, 30.0, 10.0, 30.0, 20.0]]}
    assert im.boxes[1].mask == {"polygons": [[0.0, 3.0, 64.0, 3.0, 9.0, 48.0]]}
    (tmp_path / "n").mkdir()
    recs = _records(tmp_path / "n", 1)  # (its masks are checked before anything is written)
    recs.images[0].boxes[0].mask = {"polygons": [[1.0, 1.0, float("nan"), 2.0, 3.0, 3.0]]}
    with pytest.raises(ValidationError, match="not finite"):
        s.import_records(recs)
    s.close()
