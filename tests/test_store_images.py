"""Images: content addressing, depth, metadata, filters and next/previous."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from labeling.errors import NotFound, ValidationError
from labeling.store import Store


def _rgb(seed: int, h: int = 24, w: int = 32) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_array_round_trips_exactly(store: Store) -> None:
    a = _rgb(1)
    i = store.images.add(a, name="a.png")
    np.testing.assert_array_equal(store.images.load_rgb(i), a)
    row = store.images.get(i)
    assert (row["width"], row["height"], row["name"]) == (32, 24, "a.png")
    assert Path(row["path"]).is_file()
    assert Path(row["path"]).is_relative_to(store.media_dir)


def test_content_addressed_same_bytes_stored_once(store: Store, tmp_path: Path) -> None:
    a = _rgb(2)
    p = tmp_path / "x.jpg"
    cv2.imwrite(str(p), cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    i1 = store.images.add(p)
    i2 = store.images.add(p.read_bytes(), split="val")  # same bytes: same id, nothing changed
    assert i1 == i2
    assert store.images.count() == 1
    assert store.images.get(i1)["split"] == "train"
    assert store.images.get(i1)["name"] == "x.jpg"
    # The JPEG is kept byte for byte.
    assert Path(store.images.get(i1)["path"]).read_bytes() == p.read_bytes()
    assert Path(store.images.get(i1)["path"]).suffix == ".jpg"
    files = [f for f in store.media_dir.rglob("*") if f.is_file()]
    assert len(files) == 1
    assert store.images.add(_rgb(3)) != i1


def test_two_stores_share_file_and_media(tmp_path: Path) -> None:
    a, b = Store.open(tmp_path / "s.db"), Store.open(tmp_path / "s.db")
    i = a.images.add(_rgb(4))
    assert b.images.add(_rgb(4)) == i
    assert b.images.count() == 1
    a.close()
    b.close()


def test_depth_uint16_float_and_png(store: Store, tmp_path: Path) -> None:
    d = np.arange(24 * 32, dtype=np.uint16).reshape(24, 32)
    i = store.images.add(_rgb(5), depth=d)
    np.testing.assert_array_equal(store.images.load_depth(i), d)
    m = store.images.load_depth_m(i)
    assert m.dtype == np.float32 and np.isnan(m[0, 0]) and m[0, 1] == pytest.approx(0.001)

    f = np.full((24, 32), 2.5, np.float32)
    f[0, 0] = np.nan
    j = store.images.add(_rgb(6), depth=f, depth_scale=5000.0)
    raw = store.images.load_depth(j)
    assert raw[1, 1] == 12500 and raw[0, 0] == 0
    assert store.images.get(j)["depth_scale"] == 5000.0
    assert store.images.load_depth_m(j)[1, 1] == pytest.approx(2.5)

    p = tmp_path / "d.png"
    cv2.imwrite(str(p), d)
    k = store.images.add(_rgb(7), depth=p)
    np.testing.assert_array_equal(store.images.load_depth(k), d)
    assert store.images.load_depth(store.images.add(_rgb(8))) is None


def test_depth_size_must_match(store: Store) -> None:
    with pytest.raises(ValidationError, match="aligned"):
        store.images.add(_rgb(9), depth=np.zeros((10, 10), np.uint16))
    assert store.images.count() == 0


def test_metadata_round_trip(store: Store) -> None:
    intr = {"fx": 600.0, "fy": 601.0, "cx": 16.0, "cy": 12.0, "width": 32, "height": 24,
            "distortion": [0.1, 0, 0, 0, 0]}
    i = store.images.add(_rgb(10), split="val", source="bag", intrinsics=intr,
                        capture_time=12.5, pose=(1.0, 2.0, 0.5), meta={"topic": "/cam"})
    row = store.images.get(i)
    assert row["intrinsics"] == intr
    assert row["pose"] == (1.0, 2.0, 0.5)
    assert (row["split"], row["source"], row["capture_time"]) == ("val", "bag", 12.5)
    assert row["meta"] == {"topic": "/cam"}


def test_bad_values_are_named(store: Store, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="'holdout'"):
        store.images.add(_rgb(11), split="holdout")
    with pytest.raises(ValidationError, match="'camera'"):
        store.images.add(_rgb(11), source="camera")
    with pytest.raises(ValidationError, match="missing.png"):
        store.images.add(tmp_path / "missing.png")
    with pytest.raises(ValidationError, match="not an image"):
        store.images.add(b"hello world")
    with pytest.raises(ValidationError, match="fx"):
        store.images.add(_rgb(11), intrinsics={"fy": 1, "cx": 1, "cy": 1})
    with pytest.raises(NotFound):
        store.images.get(12345)
    assert store.images.count() == 0
    assert not any(f.is_file() for f in store.media_dir.rglob("*"))


def _dataset(store: Store) -> list[int]:
    """10 images: even ids train, odd val; every 3rd has a staircase; #4 a model box;
    #7 flagged; #9 no boxes."""
    ids = [store.images.add(_rgb(100 + k), split="train" if k % 2 == 0 else "val")
           for k in range(10)]
    for k, i in enumerate(ids):
        if k == 9:
            continue
        store.boxes.add(i, "staircase" if k % 3 == 0 else "person", 1, 1, 10, 10)
    store.boxes.add(ids[4], "escalator", 2, 2, 8, 8, source="model:1", score=0.9)
    store.images.set_flag(ids[7])
    return ids


def test_filters(store: Store) -> None:
    ids = _dataset(store)
    assert [r["id"] for r in store.images.find(split="val")] == ids[1::2]
    assert [r["id"] for r in store.images.find(class_name="staircase")] == [
        ids[0], ids[3], ids[6]]
    assert [r["id"] for r in store.images.find(unlabeled=True)] == [ids[9]]
    assert [r["id"] for r in store.images.find(needs_review=True)] == [ids[4], ids[7]]
    assert store.images.count(needs_review=False) == 8
    assert store.images.count(split="train", class_name="staircase") == 2
    assert [r["id"] for r in store.images.find(limit=3, offset=2)] == ids[2:5]
    # Reviewing the model box clears needs_review for image 4.
    b = store.boxes.of_image(ids[4], source="model")[0]
    store.boxes.update(b["id"], b["version"], review="accepted")
    assert [r["id"] for r in store.images.find(needs_review=True)] == [ids[7]]
    store.images.set_flag(ids[7], False)
    assert store.images.count(needs_review=True) == 0
    with pytest.raises(ValidationError, match="'chair'"):
        store.images.find(class_name="chair")


def test_next_prev(store: Store) -> None:
    ids = _dataset(store)
    assert store.images.next()["id"] == ids[0]
    assert store.images.prev()["id"] == ids[-1]
    assert store.images.next(ids[0])["id"] == ids[1]
    assert store.images.next(ids[-1]) is None
    assert store.images.prev(ids[0]) is None
    assert store.images.next(ids[0], split="val")["id"] == ids[1]
    assert store.images.next(ids[1], split="val")["id"] == ids[3]
    assert store.images.prev(ids[9], split="train")["id"] == ids[8]
    assert store.images.next(ids[0], class_name="staircase")["id"] == ids[3]
    assert store.images.prev(ids[6], class_name="staircase")["id"] == ids[3]
    assert store.images.next(ids[6], class_name="staircase") is None
    assert store.images.next(ids[0], class_name="staircase", split="val")["id"] == ids[3]
    assert store.images.next(ids[3], class_name="staircase", split="val") is None
    assert store.images.next(None, unlabeled=True)["id"] == ids[9]
    assert store.images.next(ids[4], needs_review=True)["id"] == ids[7]
    assert store.images.prev(ids[7], needs_review=True)["id"] == ids[4]
    assert store.images.next(ids[0], needs_review=True, split="val")["id"] == ids[7]
    with pytest.raises(ValidationError, match="colour"):
        store.images.next(ids[0], colour="red")


def test_read_queries_use_indexes(store: Store) -> None:
    _dataset(store)
    plans = []
    for sql in (
        "SELECT i.* FROM images i WHERE i.id > 1 AND i.split = 'val' ORDER BY i.id LIMIT 1",
        "SELECT i.* FROM images i WHERE i.id > 1 AND i.n_boxes = 0 ORDER BY i.id LIMIT 1",
        "SELECT i.* FROM images i WHERE i.id > 1 AND (i.n_pending > 0 OR i.flagged = 1) "
        "ORDER BY i.id LIMIT 1",
        "SELECT i.* FROM boxes b CROSS JOIN images i ON i.id = b.image_id WHERE "
        "b.class_id = 5 AND b.image_id > 1 ORDER BY b.image_id LIMIT 1",
    ):
        plan = " ".join(r[3] for r in store.db.execute("EXPLAIN QUERY PLAN " + sql))
        plans.append(plan)
        assert "USING" in plan and "TEMP B-TREE" not in plan, plan
    assert "idx_images_unlabeled" in plans[1] or "idx_images_split" not in plans[1]
    assert "idx_images_review" in plans[2]
    assert "idx_boxes_class" in plans[3]


def test_set_split_and_delete(store: Store) -> None:
    ids = _dataset(store)
    store.images.set_split(ids[0], "test")
    assert store.images.count(split="test") == 1
    assert store.images.set_splits(ids[1:3], "test") == 2
    assert store.images.count(split="test") == 3
    with pytest.raises(ValidationError):
        store.images.set_split(ids[0], "nope")
    with pytest.raises(NotFound):
        store.images.set_split(9999, "val")
    store.images.delete(ids[0])
    assert store.images.count() == 9
    assert store.db.execute("SELECT COUNT(*) FROM boxes WHERE image_id = ?",
                            (ids[0],)).fetchone()[0] == 0
    keep = store.media_dir / "ab" / "notes.txt"  # not content-addressed: never collected
    keep.parent.mkdir(exist_ok=True)
    keep.write_text("x")
    assert store.gc_media() == 1
    assert keep.is_file()
    assert store.gc_media() == 0


def test_failed_outer_transaction_leaves_no_media(store: Store) -> None:
    """A caller grouping many add_image calls (bag import) that fails half way leaves
    neither rows nor files; a caught inner failure undoes only its own files."""
    keep = store.images.add(_rgb(50))
    with pytest.raises(RuntimeError):
        with store.atomic():
            store.images.add(_rgb(51), depth=np.ones((24, 32), np.uint16))
            store.images.add(_rgb(52))
            raise RuntimeError("bag reader failed")
    assert [r["id"] for r in store.images.find()] == [keep]
    assert len([f for f in store.media_dir.rglob("*") if f.is_file()]) == 1
    with store.atomic():
        store.images.add(_rgb(53))
        try:
            with store.atomic():
                store.images.add(_rgb(54))
                raise RuntimeError("inner")
        except RuntimeError:
            pass
    assert store.images.count() == 2
    assert len([f for f in store.media_dir.rglob("*") if f.is_file()]) == 2


def test_header_size_matches_decoder(tmp_path: Path) -> None:
    """Imports read sizes from headers (no decode); they must agree with OpenCV's decode,
    for baseline and progressive JPEG, PNG, and the real photos in ../shared when present."""
    from labeling import media
    from tests.conftest import REALDATA

    a = _rgb(60, h=37, w=53)
    bgr = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    samples = [cv2.imencode(".png", bgr)[1].tobytes(),
               cv2.imencode(".jpg", bgr)[1].tobytes(),
               cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()]
    if REALDATA.is_dir():
        samples += [p.read_bytes() for p in sorted(REALDATA.rglob("*.jpg"))[:15]]
        samples += [p.read_bytes() for p in sorted(REALDATA.rglob("*.png"))[:5]]
    for data in samples:
        size = media.header_size(data)
        assert size is not None
        assert size == media.decode_rgb(data).shape[1::-1]
