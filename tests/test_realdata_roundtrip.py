"""Exports re-import to the same store content ([realdata] 8): a property test over generated
stores, every format, with stored names that hold folders (also ones named like a layout's own:
images/, labels/, train/, Annotations/), spaces, dots and non-ASCII letters, classes no box
uses, and occlusion levels where the format carries them."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labeling.formats import read_dataset, write_dataset
from labeling.records import OCCLUSION_LEVELS, BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store
from tests.conftest import scratch_dir
from tests.test_formats_roundtrip import boxes_for, png_bytes

FORMATS = ("coco", "yolo", "voc", "labelme")
KEEPS_OCCLUSION = {"coco", "voc", "labelme"}
TOL = {"coco": 1e-6, "labelme": 1e-6, "voc": 1e-4}  # px; yolo: 1e-4 of the image size

segment = st.one_of(
    st.sampled_from(["images", "labels", "train", "val", "Annotations", "JPEGImages", "data", "obj_train_data",
                     "cam 1", "Küche", "日本", "x.y"]),
    st.text(alphabet="abcXYZ09 _-.üßé日本", min_size=1, max_size=8).filter(
        lambda t: not t.startswith(".") and t.strip(" .") == t and t not in (".", "..")),
)


@st.composite
def stores(draw):
    """Records as a store holds them: unique names (case-insensitive stems, as the flattest
    layout needs) with 0-2 folders, classes some of which no box uses."""
    classes = draw(st.lists(st.sampled_from(["staircase", "glass door", "person", "Stufe ü", "电梯", "wet_floor"]),
                            min_size=1, max_size=4, unique=True))
    n = draw(st.integers(1, 5))
    seeds = draw(st.lists(st.integers(0, 10_000), min_size=n, max_size=n, unique=True))
    images, stems = [], set()
    for i, seed in enumerate(seeds):
        folders = draw(st.lists(segment, max_size=2))
        leaf = draw(segment)
        name = "/".join([*folders, f"{leaf} {i}.png"])
        stem = name.rpartition(".")[0].lower()
        if stem in stems:
            continue
        stems.add(stem)
        w, h = draw(st.integers(4, 40)), draw(st.integers(4, 40))
        boxes = draw(boxes_for(w, h, classes))
        for b in boxes:
            b.occlusion = draw(st.sampled_from(OCCLUSION_LEVELS))
        images.append(ImageRecord(name=name, width=w, height=h, data=png_bytes(w, h, seed), boxes=boxes,
                                  split=draw(st.sampled_from(["train", "val", "test"]))))
    return DatasetRecords(classes=classes, images=images)


def _key(im: ImageRecord) -> str:
    return hashlib.sha256(im.data if im.data is not None else Path(im.file).read_bytes()).hexdigest()


def _same_content(a: DatasetRecords, b: DatasetRecords, fmt: str) -> None:
    assert sorted(a.classes) == sorted(b.classes)
    got = {_key(im): im for im in b.images}
    assert len(got) == len(a.images) == len(b.images)
    for im in a.images:
        back = got[_key(im)]
        assert (back.name, back.split, back.width, back.height) == (im.name, im.split, im.width, im.height)
        tol_x, tol_y = TOL.get(fmt, 1e-4 * im.width), TOL.get(fmt, 1e-4 * im.height)
        left: list[BoxRecord] = list(back.boxes)
        assert len(left) == len(im.boxes)
        for want in im.boxes:
            j = min(range(len(left)), key=lambda k: float("inf") if left[k].class_name != want.class_name else
                    max(abs(left[k].x1 - want.x1), abs(left[k].y1 - want.y1), abs(left[k].x2 - want.x2),
                        abs(left[k].y2 - want.y2)))
            have = left.pop(j)
            assert have.class_name == want.class_name
            assert abs(have.x1 - want.x1) <= tol_x and abs(have.x2 - want.x2) <= tol_x
            assert abs(have.y1 - want.y1) <= tol_y and abs(have.y2 - want.y2) <= tol_y
            if fmt in KEEPS_OCCLUSION:
                assert have.occlusion == want.occlusion


@pytest.mark.parametrize("fmt", FORMATS)
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ds=stores())
def test_every_export_reimports_to_the_same_store_content(tmp_path_factory, fmt: str, ds: DatasetRecords) -> None:
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        with Store.open(d / "a.db") as s1, Store.open(d / "b.db") as s2:
            s1.import_records(ds, add_classes=True)
            exported = s1.export_records()
            write_dataset(fmt, exported, d / "out")
            s2.import_records(read_dataset(fmt, d / "out"), add_classes=True)
            back = s2.export_records()
        _same_content(exported, back, fmt)


def test_a_yolo_export_of_names_with_folders_imports_back(tmp_path: Path) -> None:
    """The case the issue names: images stored as "images/a.png" and "cam 1/JPEGImages/b.png"
    (a folder named like a layout's own) used to fail ("label file has no matching image")."""
    ims = [ImageRecord(name=n, width=8, height=6, data=png_bytes(8, 6, i), split="train",
                       boxes=[BoxRecord("person", 1, 1, 5, 4)])
           for i, n in enumerate(["images/a.png", "cam 1/JPEGImages/b.png", "train/c.png"])]
    write_dataset("yolo", DatasetRecords(classes=["person"], images=ims), tmp_path / "y")
    back = read_dataset("yolo", tmp_path / "y")
    assert sorted((im.name, im.split, len(im.boxes)) for im in back.images) == [
        ("cam 1/JPEGImages/b.png", "train", 1), ("images/a.png", "train", 1), ("train/c.png", "train", 1)]
