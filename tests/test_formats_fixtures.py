"""Real exports written by other tools (Datumaro's test assets, a Roboflow VOC dataset, Open3D's
RGB-D test frames) import without edits, with the boxes those tools meant."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from PIL import Image

from labeling.errors import ImportFormatError
from labeling.formats import read_dataset
from tests.conftest import REALDATA, needs_shared

pytestmark = needs_shared
A = REALDATA / "annotations" / "datumaro" / "tests" / "assets"
STAIRS = REALDATA / "hazards" / "laas_stairs_roboflow_voc"
RGBD = REALDATA / "rgbd" / "open3d_testdata"


def boxes(recs):
    return {(im.split, im.name): [(b.class_name, round(b.x1, 3), round(b.y1, 3), round(b.x2, 3),
                                   round(b.y2, 3)) for b in im.boxes] for im in recs.images}


def test_datumaro_coco_instances_folder() -> None:
    r = read_dataset("coco", A / "coco_dataset" / "coco_instances")
    assert r.classes == ["a", "b", "c"]
    assert boxes(r) == {("train", "a.jpg"): [("b", 2, 2, 5, 3)],
                        ("val", "b.jpg"): [("a", 0, 0, 1, 2), ("b", 0, 0, 1, 9)]}
    assert {(im.width, im.height) for im in r.images} == {(10, 5), (5, 10)}


def test_coco_single_json_finds_images_by_split_name() -> None:
    r = read_dataset("coco", A / "coco_dataset" / "coco_instances" / "annotations" / "instances_val.json")
    assert [im.file.name for im in r.images] == ["b.jpg"] and r.images[0].split == "val"
    r = read_dataset("coco", A / "coco_dataset" / "coco_instances" / "annotations" / "instances_val.json",
                     images=A / "coco_dataset" / "coco_instances" / "images", split="test")
    assert r.images[0].split == "test"


def test_roboflow_coco_and_yolo_agree() -> None:
    c = read_dataset("coco", A / "roboflow_dataset" / "coco")
    y = read_dataset("yolo", A / "roboflow_dataset" / "yolo")
    assert c.classes == y.classes == ["label_0", "label_1"]
    assert boxes(c) == boxes(y)
    assert boxes(c)[("val", "val_001.jpg")] == [("label_0", 0, 0, 1, 2), ("label_1", 0, 0, 9, 1)]


@pytest.mark.parametrize("layout", ["strict", "labels", "annotations"])
def test_darknet_and_loose_yolo_layouts(layout: str) -> None:
    r = read_dataset("yolo", A / "yolo_dataset" / layout)
    assert r.classes == [f"label_{i}" for i in range(10)]
    want = [("label_2", 0, 2, 4, 4), ("label_4", 3, 3, 5, 6)]
    got = boxes(r)
    assert all(v == want for v in got.values())
    splits = sorted(s for s, _ in got)
    assert splits == (["train", "val"] if layout == "labels" else ["train"])


def test_roboflow_voc_stairs() -> None:
    """The Roboflow export's train/ valid/ test/ folders name the splits."""
    r = read_dataset("voc", STAIRS)
    assert r.classes == ["Stairs"]
    by_split = {s: [im for im in r.images if im.split == s] for s in ("train", "val", "test")}
    assert [len(v) for v in by_split.values()] == [474, 46, 22] and len(r.images) == 542
    test = by_split["test"]
    assert sum(len(i.boxes) for i in test) == 74
    assert all((im.width, im.height) == (416, 416) for im in r.images)
    first = next(im for im in test if im.name.startswith("0018_png"))
    assert (first.boxes[0].x1, first.boxes[0].y1, first.boxes[0].x2, first.boxes[0].y2) == (1, 299, 38, 407)


def test_voc_without_images_names_the_missing_file(tmp_path: Path) -> None:
    """Datumaro's VOC asset ships the XML only: refused, naming the file and the field. With the
    image supplied (20x10, the size the XML states) it imports."""
    src = A / "voc_dataset" / "voc_dataset1"
    with pytest.raises(ImportFormatError, match=r"2007_000001\.xml: field 'annotation\.filename': "
                                                 r"image file '2007_000001\.jpg' not found"):
        read_dataset("voc", src)
    shutil.copytree(src, tmp_path / "voc")
    (tmp_path / "voc" / "JPEGImages").mkdir()
    Image.new("RGB", (20, 10)).save(tmp_path / "voc" / "JPEGImages" / "2007_000001.jpg")
    r = read_dataset("voc", tmp_path / "voc")
    assert boxes(r)[("train", "2007_000001.jpg")] == [("cat", 1, 2, 3, 4), ("person", 4, 5, 6, 7)]


def test_open3d_rgbd_frames_all_import() -> None:
    r = read_dataset("rgbd", RGBD, intrinsics=RGBD / "camera_primesense.json")
    names = [im.name for im in r.images]
    assert names[:5] == [f"RGBD/color/0000{i}.jpg" for i in range(5)]
    assert sorted(names[5:]) == ["RGBD/other_formats/NYU_color.ppm", "RGBD/other_formats/SUN_color.jpg",
                                 "RGBD/other_formats/TUM_color.png"]
    for im in r.images:
        assert (im.width, im.height) == (640, 480)
        assert im.intrinsics["fx"] == 525.0 and im.intrinsics["cx"] == 319.5
        assert im.depth_file is not None or im.depth_data is not None
    tum = next(im for im in r.images if "TUM" in im.name)
    assert tum.depth_scale == 5000.0 and tum.depth_file.name == "TUM_depth.png"


def test_real_fixtures_into_the_store(store) -> None:
    """End to end: each fixture in one transaction; unknown classes refused, then mapped."""
    from labeling.errors import UnknownClasses

    with pytest.raises(UnknownClasses, match="Stairs"):
        store.import_records(read_dataset("voc", STAIRS / "test"))
    assert store.info()["tables"]["images"] == 0
    s = store.import_records(read_dataset("voc", STAIRS / "test",
                                          class_map={"Stairs": "staircase"}))
    assert s["images"] == 22 and s["boxes"] == 74
    s = store.import_records(read_dataset("coco", A / "roboflow_dataset" / "coco"), add_classes=True)
    # Datumaro's three placeholder JPEGs are the same bytes: stored once, boxes merged onto it
    assert s["images"] == 1 and s["boxes"] == 4 and s["classes_added"] == ["label_0", "label_1"]
    s = store.import_records(read_dataset("rgbd", RGBD, intrinsics=RGBD / "camera_primesense.json"))
    assert s["images"] == 8
    ids = [i["id"] for i in store.images.find() if i["name"].endswith("SUN_color.jpg")]
    depth = store.images.load_depth(ids[0])
    assert depth.dtype.name == "uint16" and 1000 < depth[depth > 0].mean() < 9000  # mm, decoded


def test_cvat_xml_exports_bonus_format() -> None:
    cv = A / "cvat_dataset" / "for_images"
    task = read_dataset("cvat", cv / "export_task" / "train.xml")
    assert task.classes == ["label1", "label2"]
    assert boxes(task) == {("train", "img0.jpg"): [("label1", 0, 2, 4, 4)], ("train", "img1.jpg"): []}
    assert task.images[0].boxes[0].occlusion == "high"
    proj = read_dataset("cvat", cv / "export_project")
    assert sorted(s for s, _ in boxes(proj)) == ["test", "test", "train", "train", "val", "val"]
    assert all(b == [("label1", 1, 2, 6, 5)] for (s, n), b in boxes(proj).items() if n == "img1.jpg")
