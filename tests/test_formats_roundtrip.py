"""Export then import is lossless for images, boxes and classes, in every format.

Tolerances (documented in each format module): COCO and labelme write exact floats (1e-6 px
asserted), VOC writes 4 decimals (1e-4 px), YOLO writes normalised values with 8 decimals
(1e-4 relative asserted, i.e. 1e-4 * image size in px).
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from labeling.formats import read_dataset, write_dataset
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from tests.conftest import scratch_dir

FORMATS = ("coco", "yolo", "voc", "labelme")
TOL = {"coco": 1e-6, "labelme": 1e-6, "voc": 1e-4}  # px; yolo: relative


def png_bytes(w: int, h: int, seed: int) -> bytes:
    im = Image.new("RGB", (w, h), ((seed * 37) % 256, (seed * 91) % 256, (seed // 7) % 256))
    im.putpixel((0, 0), (seed % 256, (seed >> 8) % 256, 7))
    buf = io.BytesIO()
    im.save(buf, format="PNG")
    return buf.getvalue()


class_names = st.lists(st.from_regex(r"[a-z][a-z0-9_ ]{0,10}[a-z0-9]", fullmatch=True),
                       min_size=1, max_size=4, unique=True)


@st.composite
def boxes_for(draw, w: int, h: int, classes: list[str]):
    out = []
    for _ in range(draw(st.integers(0, 4))):
        x1 = draw(st.floats(0, w - 1, allow_nan=False))
        y1 = draw(st.floats(0, h - 1, allow_nan=False))
        x2 = draw(st.floats(min(x1 + 0.5, w), w, allow_nan=False))
        y2 = draw(st.floats(min(y1 + 0.5, h), h, allow_nan=False))
        if draw(st.booleans()):  # integer boxes too, as most tools write them
            x1, y1, x2, y2 = float(int(x1)), float(int(y1)), float(int(x2) or w), float(int(y2) or h)
            if x2 <= x1 or y2 <= y1:
                continue
        out.append(BoxRecord(draw(st.sampled_from(classes)), x1, y1, x2, y2))
    return out


@st.composite
def datasets(draw):
    classes = draw(class_names)
    n = draw(st.integers(1, 4))
    images = []
    seeds = draw(st.lists(st.integers(0, 10_000), min_size=n, max_size=n, unique=True))
    for i, seed in enumerate(seeds):
        w, h = draw(st.integers(2, 40)), draw(st.integers(2, 40))
        images.append(ImageRecord(
            name=f"img_{i}.png", width=w, height=h, data=png_bytes(w, h, seed),
            boxes=draw(boxes_for(w, h, classes)), split=draw(st.sampled_from(["train", "val", "test"]))))
    return DatasetRecords(classes=classes, images=images)


def content_key(im: ImageRecord) -> str:
    data = im.data if im.data is not None else Path(im.file).read_bytes()
    return hashlib.sha256(data).hexdigest()


def assert_same(a: DatasetRecords, b: DatasetRecords, fmt: str) -> None:
    assert sorted(a.classes) == sorted(b.classes)
    by_key = {content_key(im): im for im in b.images}
    assert len(by_key) == len(b.images) == len(a.images)
    for im in a.images:
        got = by_key[content_key(im)]
        assert (got.width, got.height, got.split) == (im.width, im.height, im.split)
        assert len(got.boxes) == len(im.boxes)
        tol_x = TOL.get(fmt, 1e-4 * im.width)
        tol_y = TOL.get(fmt, 1e-4 * im.height)
        left = list(got.boxes)
        for want in im.boxes:  # match each box to the closest one of its class that is left
            dist = [max(abs(h.x1 - want.x1), abs(h.y1 - want.y1), abs(h.x2 - want.x2),
                        abs(h.y2 - want.y2)) if h.class_name == want.class_name else float("inf")
                    for h in left]
            have = left.pop(min(range(len(left)), key=dist.__getitem__))
            assert have.class_name == want.class_name
            assert abs(have.x1 - want.x1) <= tol_x and abs(have.x2 - want.x2) <= tol_x
            assert abs(have.y1 - want.y1) <= tol_y and abs(have.y2 - want.y2) <= tol_y


@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ds=datasets())
def test_write_then_read_is_lossless(tmp_path_factory, fmt: str, ds: DatasetRecords) -> None:
    with scratch_dir(tmp_path_factory) as d:
        write_dataset(fmt, ds, Path(d) / "out")
        back = read_dataset(fmt, Path(d) / "out")
        assert_same(ds, back, fmt)


@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ds=datasets())
def test_round_trip_through_the_store(tmp_path_factory, fmt: str, ds: DatasetRecords) -> None:
    """import -> export FORMAT -> import into a second store: same images, boxes, classes."""
    from labeling.store import Store

    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        s1, s2 = Store.open(d / "a.db"), Store.open(d / "b.db")
        try:
            s1.import_records(ds, add_classes=True)
            exported = s1.export_records()
            write_dataset(fmt, exported, d / "out")
            s2.import_records(read_dataset(fmt, d / "out"), add_classes=True)
            back = s2.export_records()
        finally:
            s1.close()
            s2.close()
        # the store adds its default taxonomy; both stores have it, so compare the store lists
        assert_same(exported, back, fmt)
        assert sorted(back.classes) == sorted(exported.classes)


def test_names_are_kept_and_clashes_renamed(tmp_path: Path) -> None:
    ims = [ImageRecord(name="a.png", width=4, height=4, data=png_bytes(4, 4, 1), split="train"),
           ImageRecord(name="a.png", width=4, height=4, data=png_bytes(4, 4, 2), split="val"),
           ImageRecord(name="a.jpg", width=4, height=4, data=png_bytes(4, 4, 3), split="train")]
    ds = DatasetRecords(classes=["x"], images=ims)
    write_dataset("voc", ds, tmp_path / "voc")
    names = sorted(p.name for p in (tmp_path / "voc" / "JPEGImages").iterdir())
    assert names == ["a.png", "a_1.png", "a_2.png"]  # a.jpg holds PNG bytes: named for them
    write_dataset("yolo", ds, tmp_path / "yolo")
    assert (tmp_path / "yolo" / "images" / "val" / "a.png").is_file()
    back = read_dataset("yolo", tmp_path / "yolo")
    assert sorted((i.split, i.name) for i in back.images) == [
        ("train", "a.png"), ("train", "a_1.png"), ("val", "a.png")]
