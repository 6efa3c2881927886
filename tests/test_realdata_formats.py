"""Real users' exports open ([realdata] 1, 7, 9) and broken or hostile ones do not get in
([safe] 5, format side): class lists naming classes no box uses, labelme read as labelme2coco
reads it, the pixel limit on stated and header sizes, unknown occlusion values, non-UTF-8 file
names, garbage zips and symbolic links that leave the dataset folder."""

from __future__ import annotations

import json
import os
import uuid
import zipfile
from pathlib import Path

import pytest
from PIL import Image

from app.cli.main import main
from labeling.errors import ImportFormatError
from labeling.formats import read_dataset
from labeling.store import Store
from tests.conftest import REALDATA, needs_shared

A = REALDATA / "annotations" / "datumaro" / "tests" / "assets"


def _png(p: Path, w: int = 40, h: int = 30, c: int = 0) -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (w, h), (c, 100, 200)).save(p)
    return p


def _store_classes(db: Path) -> list[str]:
    with Store.open(db) as s:
        return s.classes.names()


def _boxes(db: Path) -> list[tuple]:
    with Store.open(db) as s:
        return sorted((b["class_name"], round(b["x1"], 3), round(b["y1"], 3), round(b["x2"], 3), round(b["y2"], 3))
                      for im in s.images.find() for b in s.boxes.of_image(im["id"]))


# ------------------------------------------------------------------ 1. unused classes


def _darknet(d: Path, names: list[str], lines: str) -> Path:
    """A Darknet / CVAT YOLO 1.1 export: obj.names, obj.data, train.txt, obj_train_data/."""
    _png(d / "obj_train_data" / "a.png")
    (d / "obj_train_data" / "a.txt").write_text(lines)
    (d / "obj.names").write_text("".join(f"{n}\n" for n in names))
    (d / "train.txt").write_text("data/obj_train_data/a.png\n")
    (d / "obj.data").write_text(f"classes = {len(names)}\ntrain = data/train.txt\nnames = data/obj.names\n"
                                "backup = backup/\n")
    return d


def test_yolo_names_that_no_box_uses_do_not_block_the_import(tmp_path: Path, capsys) -> None:
    d = _darknet(tmp_path / "yolo", ["cat", "dog", "Stairs", "tv", "sofa"], "2 0.5 0.5 0.5 0.5\n")
    db = tmp_path / "h.db"
    rc = main(["--db", str(db), "import", "yolo", str(d), "--map", "Stairs=staircase"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "skipped 4 classes that no box uses (not in the store): cat, dog, tv, sofa" in cap.err
    assert not {"cat", "dog", "tv", "sofa"} & set(_store_classes(db))
    assert _boxes(db) == [("staircase", 10.0, 7.5, 30.0, 22.5)]
    # a class that boxes use must still be known or mapped, and the error names it
    d2 = _darknet(tmp_path / "yolo2", ["cat", "Stairs"], "0 0.5 0.5 0.5 0.5\n")
    rc = main(["--db", str(db), "import", "yolo", str(d2), "--map", "Stairs=staircase"])
    assert rc == 1 and "unknown classes: 'cat'" in capsys.readouterr().err
    # --add-classes adds the whole list, unused classes too (an export's class list survives)
    db3 = tmp_path / "h3.db"
    assert main(["--db", str(db3), "import", "yolo", str(d), "--add-classes"]) == 0
    assert {"cat", "dog", "Stairs", "tv", "sofa"} <= set(_store_classes(db3))


def test_data_yaml_and_coco_categories_and_labels_txt_likewise(tmp_path: Path, capsys) -> None:
    y = tmp_path / "ultra"
    _png(y / "images" / "train" / "a.png")
    (y / "labels" / "train").mkdir(parents=True)
    (y / "labels" / "train" / "a.txt").write_text("1 0.5 0.5 0.2 0.2\n")
    (y / "data.yaml").write_text("train: images/train\nnc: 3\nnames: ['car', 'person', 'bus']\n")
    c = tmp_path / "coco"
    _png(c / "a.png")
    (c / "ann.json").write_text(json.dumps({
        "images": [{"id": 1, "file_name": "a.png", "width": 40, "height": 30}],
        "categories": [{"id": 1, "name": "glass_door"}, {"id": 7, "name": "zebra"}, {"id": 9, "name": "kite"}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 2, 10, 10]}]}))
    lm = tmp_path / "lm"
    _png(lm / "a.png")
    (lm / "labels.txt").write_text("__ignore__\n_background_\nperson\nunicorn\n")
    (lm / "a.json").write_text(json.dumps(_labelme_doc("a.png", [_shape("person", [[1, 1], [9, 9]], "rectangle")])))
    db = tmp_path / "h.db"
    for fmt, path, skipped in (("yolo", y, "car, bus"), ("coco", c / "ann.json", "zebra, kite"),
                               ("labelme", lm, "unicorn")):
        rc = main(["--db", str(db), "import", fmt, str(path)])
        cap = capsys.readouterr()
        assert rc == 0, (fmt, cap.err)
        assert f"skipped {skipped.count(',') + 1} classes that no box uses (not in the store): {skipped}" in cap.err
    assert set(_store_classes(db)) == set(Store.memory().classes.names())  # nothing added


@needs_shared
def test_real_datumaro_yolo_export_with_ten_names_and_two_used(tmp_path: Path, capsys) -> None:
    db = tmp_path / "h.db"
    rc = main(["--db", str(db), "import", "yolo", str(A / "yolo_dataset" / "strict"),
               "--map", "label_2=staircase", "--map", "label_4=person"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "skipped 8 classes" in cap.err
    assert [b[0] for b in _boxes(db)] == ["person", "staircase"]


# ------------------------------------------------------------------ 7. labelme as labelme2coco


def _shape(label: str, points: list, kind: str = "polygon", group_id=None) -> dict:
    return {"label": label, "points": points, "group_id": group_id, "description": "",
            "shape_type": kind, "flags": {}, "mask": None}


def _labelme_doc(image: str, shapes: list, flags: dict | None = None, w: int = 40, h: int = 30) -> dict:
    """A file as labelme 5.x writes it (imageData null: the image beside it)."""
    return {"version": "5.4.1", "flags": flags or {}, "shapes": shapes, "imagePath": image,
            "imageData": None, "imageHeight": h, "imageWidth": w}


def labelme2coco_instances(folder: Path, labels: list[str]) -> list[tuple[str, str]]:
    """The (file, label) of every annotation labelme's examples/instance_segmentation/
    labelme2coco.py writes for `folder` with `--labels` (its grouping rules: instance =
    (label, group_id), a null group_id a fresh uuid; labels not in the labels file -- among
    them __ignore__, which it skips as class -1 -- make no annotation)."""
    class_name_to_id = {n: i - 1 for i, n in enumerate(labels) if i > 0}
    out = []
    for f in sorted(folder.glob("*.json")):
        instances: dict = {}
        for shape in json.loads(f.read_text())["shapes"]:
            gid = shape.get("group_id")
            instances.setdefault((shape["label"], uuid.uuid1() if gid is None else gid), True)
        out += [(f.name, label) for (label, _g) in instances if label in class_name_to_id]
    return out


def _labelme_folder(d: Path) -> Path:
    _png(d / "kitchen.png", 64, 48)
    _png(d / "hall.png", 64, 48, 9)
    shapes = [
        # one person seen in two pieces (an arm in front): group_id 0 -> one object
        _shape("person", [[10, 5], [20, 5], [20, 30], [10, 30]], group_id=0),
        _shape("person", [[22, 8], [30, 8], [30, 20]], group_id=0),
        _shape("person", [[40, 2], [50, 2], [50, 40]]),  # another person, its own object
        _shape("glass_door", [[2, 2], [8, 44]], "rectangle"),
        _shape("__ignore__", [[0, 40], [63, 40], [63, 47], [0, 47]]),  # a region to ignore
    ]
    (d / "kitchen.json").write_text(json.dumps(_labelme_doc("kitchen.png", shapes, {"night": True, "wet_floor": False},
                                                            64, 48)))
    hall = [
        # two staircases with the same group_id number: groups are per label, so two objects
        _shape("staircase", [[1, 1], [10, 1], [10, 10]], group_id=3),
        _shape("person", [[30, 30], [35, 30], [35, 40]], group_id=3),
        _shape("staircase", [[40, 40], [60, 46]], "rectangle", group_id=3),  # joins the first
        _shape("circle_thing", [[20, 20], [25, 20]], "circle"),  # not in labels.txt: skipped
    ]
    (d / "hall.json").write_text(json.dumps(_labelme_doc("hall.png", hall, w=64, h=48)))
    (d / "labels.txt").write_text("__ignore__\n_background_\nperson\nglass_door\nstaircase\n")
    return d


def test_labelme_box_count_equals_labelme2coco(tmp_path: Path) -> None:
    d = _labelme_folder(tmp_path / "lm")
    labels = (d / "labels.txt").read_text().split()
    expected = labelme2coco_instances(d, labels)
    assert len(expected) == 5  # by hand: kitchen person x2 + glass_door, hall staircase + person
    r = read_dataset("labelme", d)
    got = [(Path(im.file).with_suffix(".json").name, b.class_name) for im in r.images for b in im.boxes]
    assert sorted(got) == sorted(expected)
    assert r.classes == ["person", "glass_door", "staircase"]
    assert "__ignore__" not in r.classes and "_background_" not in r.classes
    kitchen = next(im for im in r.images if im.name == "kitchen.png")
    person = [b for b in kitchen.boxes if b.class_name == "person"]
    assert (person[0].x1, person[0].y1, person[0].x2, person[0].y2) == (10, 5, 30, 30)  # the union
    assert len(person[0].mask["polygons"]) == 2 and len(person[1].mask["polygons"]) == 1
    assert person[0].mask["polygons"][1] == [22, 8, 30, 8, 30, 20]
    assert next(b for b in kitchen.boxes if b.class_name == "glass_door").mask is None  # a rectangle
    assert kitchen.meta == {"tags": ["night"]}  # flags that are set become image tags
    hall = next(im for im in r.images if im.name == "hall.png")
    stairs = [b for b in hall.boxes if b.class_name == "staircase"]
    assert len(stairs) == 1 and (stairs[0].x1, stairs[0].y2) == (1, 46)
    assert any("circle_thing (1)" in w for w in r.warnings)


def test_labelme_points_lines_and_background_shapes_are_no_objects(tmp_path: Path) -> None:
    """Two deliberate differences from labelme2coco, which draws a 5 px blob for a point or a
    line and keeps a shape labelled _background_ (class id 0) as an annotation."""
    d = tmp_path / "lm"
    _png(d / "a.png")
    shapes = [_shape("person", [[3, 3]], "point"), _shape("person", [[1, 1], [9, 9]], "line"),
              _shape("person", [[1, 1], [9, 9], [20, 3]], "linestrip"),
              _shape("_background_", [[0, 0], [39, 0], [39, 29]]), _shape("person", [[2, 2], [6, 8]], "rectangle")]
    (d / "a.json").write_text(json.dumps(_labelme_doc("a.png", shapes)))
    r = read_dataset("labelme", d)
    assert [(b.class_name, b.x1, b.y1, b.x2, b.y2) for b in r.images[0].boxes] == [("person", 2, 2, 6, 8)]
    assert r.classes == ["person"]


def test_labelme_import_cli_counts_and_keeps_tags(tmp_path: Path, capsys) -> None:
    d = _labelme_folder(tmp_path / "lm")
    db = tmp_path / "h.db"
    rc = main(["--db", str(db), "import", "labelme", str(d)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "5 boxes" in cap.out
    with Store.open(db) as s:
        metas = {im["name"]: s.images.get(im["id"]).get("meta") for im in s.images.find()}
    assert (metas["kitchen.png"] or {}).get("tags") == ["night"]


# ------------------------------------------------------------------ [safe] 5 and 7, format side


def test_stated_and_header_sizes_over_the_pixel_limit_are_refused(tmp_path: Path, monkeypatch) -> None:
    c = tmp_path / "coco"
    _png(c / "a.png")
    doc = {"images": [{"id": 1, "file_name": "a.png", "width": 20000, "height": 20000}],
           "categories": [{"id": 1, "name": "person"}], "annotations": []}
    (c / "ann.json").write_text(json.dumps(doc))
    with pytest.raises(ImportFormatError, match=r"ann\.json: field 'images\[0\]\.width, images\[0\]\.height': "
                                                r"20000x20000 = 400,000,000 pixels is over the limit"):
        read_dataset("coco", c / "ann.json")
    monkeypatch.setenv("HAZARDNAV_MAX_PIXELS", "1000")  # 40x30 = 1200 px: over
    for fmt, path in (("yolo", _png(tmp_path / "y" / "images" / "train" / "a.png").parents[2]),
                      ("voc", _png(tmp_path / "v" / "a.png").parent)):
        if fmt == "voc":
            (path / "a.xml").write_text("<annotation><filename>a.png</filename></annotation>")
        with pytest.raises(ImportFormatError, match=r"a\.png: 40x30 = 1,200 pixels is over the limit of 1,000"):
            read_dataset(fmt, path) if fmt == "voc" else _yolo_read(path)


def _yolo_read(path: Path):
    (path / "data.yaml").write_text("names: [person]\n")
    return read_dataset("yolo", path)


@pytest.mark.parametrize("fmt, value", [("coco", "partial"), ("voc", "2"), ("labelme", "some")])
def test_an_unknown_occlusion_value_is_refused_with_the_value(tmp_path: Path, fmt: str, value: str) -> None:
    d = tmp_path / fmt
    _png(d / "a.png")
    if fmt == "coco":
        (d / "a.json").write_text(json.dumps({
            "images": [{"id": 1, "file_name": "a.png", "width": 40, "height": 30}],
            "categories": [{"id": 1, "name": "person"}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5],
                             "attributes": {"occlusion": value}}]}))
        path = d / "a.json"
    elif fmt == "voc":
        (d / "a.xml").write_text("<annotation><filename>a.png</filename><object><name>person</name>"
                                 f"<occluded>{value}</occluded><bndbox><xmin>1</xmin><ymin>1</ymin>"
                                 "<xmax>5</xmax><ymax>5</ymax></bndbox></object></annotation>")
        path = d
    else:
        s = _shape("person", [[1, 1], [5, 5]], "rectangle")
        s["hazardnav"] = {"occlusion": value}
        (d / "a.json").write_text(json.dumps(_labelme_doc("a.png", [s])))
        path = d
    with pytest.raises(ImportFormatError, match=f"unknown occlusion level '{value}' "
                                                r"\(accepted: low, medium, high, unknown"):
        read_dataset(fmt, path)


def test_a_file_name_that_is_not_utf8_is_one_line(tmp_path: Path, capsys) -> None:
    d = tmp_path / "yolo"
    (d / "images").mkdir(parents=True)
    Image.new("RGB", (8, 6)).save(os.path.join(os.fsencode(d / "images"), b"caf\xe9.png"), format="PNG")
    (d / "data.yaml").write_text("names: [person]\n")
    db = tmp_path / "h.db"
    rc = main(["--db", str(db), "import", "yolo", str(d)])
    err = capsys.readouterr().err
    assert rc == 1
    assert "caf\\xe9.png: file name is not valid UTF-8; rename the file" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_garbage_zip_is_one_line(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "export.zip"
    bad.write_bytes(os.urandom(3000))
    db = tmp_path / "h.db"
    for fmt in ("coco", "yolo", "labelme"):
        assert main(["--db", str(db), "import", fmt, str(bad)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1] == f"Error: {bad}: not a zip archive (no zip directory found; the file is damaged or is something else named .zip)"
    # a real zip whose member is damaged: named, not a traceback
    good = tmp_path / "ok.zip"
    with zipfile.ZipFile(good, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("ann.json", json.dumps({"images": [], "categories": [], "annotations": []}) * 50)
    raw = bytearray(good.read_bytes())
    raw[40:60] = b"\x00" * 20  # inside the compressed data
    good.write_bytes(bytes(raw))
    assert main(["--db", str(db), "import", "coco", str(good)]) == 1
    err = capsys.readouterr().err
    assert "ok.zip" in err and "Traceback" not in err


def test_symlinks_out_of_the_dataset_are_refused_unless_followed(tmp_path: Path, capsys) -> None:
    outside = _png(tmp_path / "elsewhere" / "secret.png")
    d = tmp_path / "lm"
    d.mkdir()
    (d / "a.png").symlink_to(outside)
    _png(d / "b.png", c=50)
    (d / "b_link.png").symlink_to(d / "b.png")  # a link inside the dataset is fine
    (d / "a.json").write_text(json.dumps(_labelme_doc("a.png", [_shape("person", [[1, 1], [5, 5]], "rectangle")])))
    (d / "b.json").write_text(json.dumps(_labelme_doc("b_link.png", [])))
    db = tmp_path / "h.db"
    assert main(["--db", str(db), "import", "labelme", str(d)]) == 1
    err = capsys.readouterr().err
    assert f"{d / 'a.png'}: reached through the symbolic link {d / 'a.png'} -> {outside}" in err
    assert "--follow-symlinks" in err
    with Store.open(db) as s:
        assert s.images.count() == 0
    assert main(["--db", str(db), "import", "labelme", str(d), "--follow-symlinks"]) == 0
    with Store.open(db) as s:
        assert s.images.count() == 2
    # a dataset folder that is itself a link (to a disk elsewhere) is the user's own setup
    (tmp_path / "linked").symlink_to(d / "..", target_is_directory=True)
    os.unlink(d / "a.png")
    _png(d / "a.png")
    assert read_dataset("labelme", tmp_path / "linked" / "lm").images
