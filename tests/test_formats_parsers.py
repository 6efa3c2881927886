"""Format details: the box policy (1 px slop clipped, further out refused), layouts and the
exact error each malformed input gives (file + field)."""

from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import pytest
from PIL import Image

from labeling.errors import ImportFormatError
from labeling.formats import read_dataset, write_dataset
from labeling.formats.common import check_box


def _png(p: Path, w: int = 20, h: int = 10, c: int = 0) -> bytes:
    p.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (w, h), (c, 1, 2)).save(p)
    return p.read_bytes()


def test_box_slop_is_clipped_but_far_outside_is_refused() -> None:
    b = check_box(Path("f"), "x", "c", -0.6, -1.0, 20.9, 10.5, 20, 10)
    assert (b.x1, b.y1, b.x2, b.y2) == (0, 0, 20, 10)
    with pytest.raises(ImportFormatError, match="lies outside the 20x10 image"):
        check_box(Path("f"), "x", "c", -1.5, 0, 5, 5, 20, 10)
    with pytest.raises(ImportFormatError, match="empty box"):
        check_box(Path("f"), "x", "c", 5, 5, 5, 6, 20, 10)
    with pytest.raises(ImportFormatError, match="empty box"):
        check_box(Path("f"), "x", "c", 20.5, 0, 21, 6, 20, 10)  # only the slop: nothing left


def _coco(tmp: Path, doc: dict) -> Path:
    _png(tmp / "a.png")
    (tmp / "ann.json").write_text(json.dumps(doc))
    return tmp / "ann.json"


@pytest.mark.parametrize("doc,match", [
    ({"images": [], "annotations": []}, r"field 'categories': missing"),
    ({"images": {}, "categories": []}, r"field 'images': expected a list, got object"),
    ({"images": [{"id": 1, "file_name": "a.png", "width": -3, "height": 10}], "categories": []},
     r"field 'images\[0\]\.width': expected a positive integer, got -3"),
    ({"images": [{"id": 1, "file_name": "a.png"}, {"id": 1, "file_name": "a.png"}], "categories": []},
     r"field 'images\[1\]\.id': duplicate image id 1"),
    ({"images": [{"id": 1, "file_name": "../x/zz.png"}], "categories": []},
     r"field 'images\[0\]\.file_name': image file '\.\./x/zz\.png' not found"),
    ({"images": [{"id": 1, "file_name": "a.png"}], "categories": [{"id": 1, "name": "x"}],
      "annotations": [{"image_id": 1, "category_id": 2, "bbox": [0, 0, 1, 1]}]},
     r"field 'annotations\[0\]\.category_id': no category with id 2"),
    ({"images": [{"id": True, "file_name": "a.png"}], "categories": []},
     r"field 'images\[0\]\.id': expected an integer id, got boolean"),
    ({"images": [{"id": 1, "file_name": "a.png"}], "categories": [{"id": 1, "name": "x"}],
      "annotations": [{"image_id": 1, "category_id": 1, "bbox": [0, 0, -1, 1]}]},
     r"field 'annotations\[0\]\.bbox': width and height must be > 0"),
])
def test_coco_errors(tmp_path: Path, doc: dict, match: str) -> None:
    with pytest.raises(ImportFormatError, match=match):
        read_dataset("coco", _coco(tmp_path, doc))


def test_coco_nan_and_bad_json(tmp_path: Path) -> None:
    _png(tmp_path / "a.png")
    (tmp_path / "a.json").write_text('{"images": [{"id": 1, "file_name": "a.png", "width": NaN}]}')
    with pytest.raises(ImportFormatError, match="NaN is not valid JSON"):
        read_dataset("coco", tmp_path / "a.json")
    (tmp_path / "a.json").write_text('{"images": [')
    with pytest.raises(ImportFormatError, match=r"a\.json: invalid JSON at line 1 column 13"):
        read_dataset("coco", tmp_path / "a.json")


def test_coco_size_from_image_header_when_absent(tmp_path: Path) -> None:
    r = read_dataset("coco", _coco(tmp_path, {"images": [{"id": 1, "file_name": "a.png"}],
                                              "categories": []}))
    assert (r.images[0].width, r.images[0].height) == (20, 10)


def test_yolo_errors(tmp_path: Path) -> None:
    _png(tmp_path / "images" / "train" / "a.png")
    (tmp_path / "labels" / "train").mkdir(parents=True)
    (tmp_path / "data.yaml").write_text("names: {0: person, 1: staircase}\n")
    lab = tmp_path / "labels" / "train" / "a.txt"
    for text, match in [("0 0.5 0.5 0.2\n", r"a\.txt: field 'line 1': expected 'class cx cy w h', got 4"),
                        ("\n1 0.5 0.5 0.2 nan\n", r"field 'line 2': numbers must be finite"),
                        ("x 0.5 0.5 0.2 0.2\n", r"class index must be an integer, got 'x'"),
                        ("2 0.5 0.5 0.2 0.2\n", r"class index 2 out of range 0\.\.1"),
                        ("0 0.9 0.5 0.5 0.2\n", r"lies outside the 20x10 image")]:
        lab.write_text(text)
        with pytest.raises(ImportFormatError, match=match):
            read_dataset("yolo", tmp_path)
    lab.write_text("1 0.5 0.5 0.5 1.0\n0 0.1 0.1 0.3 0.1 0.3 0.2\n")  # a box and a polygon
    r = read_dataset("yolo", tmp_path)
    assert [(b.class_name, b.x1, b.y1, b.x2, b.y2) for b in r.images[0].boxes] == [
        ("staircase", 5, 0, 15, 10), ("person", 2, 1, 6, 2)]
    (tmp_path / "labels" / "train" / "orphan.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    with pytest.raises(ImportFormatError, match=r"orphan\.txt: label file has no matching image"):
        read_dataset("yolo", tmp_path)


def test_yolo_without_class_names(tmp_path: Path) -> None:
    _png(tmp_path / "images" / "a.png")
    with pytest.raises(ImportFormatError, match="no class names found"):
        read_dataset("yolo", tmp_path)


def test_voc_imagesets_and_errors(tmp_path: Path) -> None:
    _png(tmp_path / "JPEGImages" / "a.png")
    _png(tmp_path / "JPEGImages" / "b.png", c=9)
    (tmp_path / "Annotations").mkdir()
    (tmp_path / "ImageSets" / "Main").mkdir(parents=True)
    (tmp_path / "ImageSets" / "Main" / "val.txt").write_text("b\n")
    obj = "<object><name>person</name><bndbox><xmin>1</xmin><ymin>1</ymin><xmax>{}</xmax><ymax>5</ymax></bndbox></object>"
    for stem, xmax in (("a", 4), ("b", 19.5)):
        (tmp_path / "Annotations" / f"{stem}.xml").write_text(
            f"<annotation><filename>{stem}.png</filename>{obj.format(xmax)}</annotation>")
    r = read_dataset("voc", tmp_path)
    assert sorted((im.name, im.split, im.boxes[0].x2) for im in r.images) == [
        ("a.png", "train", 4), ("b.png", "val", 19.5)]
    (tmp_path / "Annotations" / "b.xml").write_text(
        "<annotation><filename>b.png</filename><object><name>x</name><bndbox><xmin>1</xmin>"
        "<ymin>1</ymin><xmax>abc</xmax><ymax>5</ymax></bndbox></object></annotation>")
    with pytest.raises(ImportFormatError, match=r"b\.xml: field 'object\[0\]\.bndbox\.xmax': expected a number, got 'abc'"):
        read_dataset("voc", tmp_path)
    (tmp_path / "Annotations" / "b.xml").write_text("<annotation><filename>b.png</filename><object>")
    with pytest.raises(ImportFormatError, match=r"b\.xml: invalid XML at line 1"):
        read_dataset("voc", tmp_path)


def test_labelme_shapes_and_embedded_image(tmp_path: Path) -> None:
    data = _png(tmp_path / "src.png", 16, 12)
    doc = {"imagePath": "gone.png", "imageData": base64.b64encode(data).decode(),
           "shapes": [{"label": "person", "points": [[10, 8], [2, 3]], "shape_type": "rectangle"},
                      {"label": "staircase", "points": [[1, 1], [5, 2], [3, 9]], "shape_type": "polygon"},
                      {"label": "dot", "points": [[1, 1]], "shape_type": "point"},
                      {"label": "ring", "points": [[8, 6], [8, 9]], "shape_type": "circle"}]}
    (tmp_path / "shots" / "val").mkdir(parents=True)
    (tmp_path / "shots" / "val" / "x.json").write_text(json.dumps(doc))
    r = read_dataset("labelme", tmp_path / "shots")
    im = r.images[0]
    assert (im.width, im.height, im.split, im.data) == (16, 12, "val", data)
    assert [(b.class_name, b.x1, b.y1, b.x2, b.y2) for b in im.boxes] == [
        ("person", 2, 3, 10, 8), ("staircase", 1, 1, 5, 9), ("ring", 5, 3, 11, 9)]
    doc["shapes"][0]["points"] = [[1, 1]]
    (tmp_path / "shots" / "val" / "x.json").write_text(json.dumps(doc))
    with pytest.raises(ImportFormatError, match=r"x\.json: field 'shapes\[0\]\.points': a rectangle needs 2 points"):
        read_dataset("labelme", tmp_path / "shots")


def test_exports_have_the_documented_layouts(tmp_path: Path) -> None:
    from labeling.records import BoxRecord, DatasetRecords, ImageRecord

    buf = io.BytesIO()
    Image.new("RGB", (10, 8)).save(buf, format="PNG")
    ds = DatasetRecords(classes=["person", "unused"], images=[ImageRecord(
        name="a.png", width=10, height=8, data=buf.getvalue(), split="val",
        boxes=[BoxRecord("person", 1, 2, 6, 8)])])
    for fmt in ("coco", "yolo", "voc", "labelme"):
        write_dataset(fmt, ds, tmp_path / fmt)
    coco = json.loads((tmp_path / "coco" / "annotations" / "instances_val.json").read_text())
    assert coco["annotations"][0]["bbox"] == [1, 2, 5, 6] and coco["annotations"][0]["area"] == 30
    assert coco["annotations"][0]["iscrowd"] == 0
    assert [c["name"] for c in coco["categories"]] == ["person", "unused"]
    assert (tmp_path / "coco" / "images" / "val" / "a.png").is_file()
    assert (tmp_path / "yolo" / "labels" / "val" / "a.txt").read_text() == "0 0.35 0.625 0.5 0.75\n"
    assert "names:\n  0: person\n  1: unused" in (tmp_path / "yolo" / "data.yaml").read_text()
    assert (tmp_path / "voc" / "ImageSets" / "Main" / "val.txt").read_text() == "a\n"
    assert "<xmax>6</xmax>" in (tmp_path / "voc" / "Annotations" / "a.xml").read_text()
    lm = json.loads((tmp_path / "labelme" / "val" / "a.json").read_text())
    assert lm["imagePath"] == "a.png" and lm["shapes"][0]["shape_type"] == "rectangle"
    for fmt in ("yolo", "voc", "labelme"):  # unused classes survive every format
        assert read_dataset(fmt, tmp_path / fmt).classes == ["person", "unused"]


def test_paths_that_leave_the_folder_are_looked_up_by_name_only(tmp_path: Path) -> None:
    """'../images/a.png' (labelme's habit) or '/abs/a.png' is never followed; the name is."""
    _png(tmp_path / "ds" / "images" / "a.png")
    (tmp_path / "ds" / "json").mkdir(parents=True)
    (tmp_path / "ds" / "json" / "a.json").write_text(json.dumps(
        {"imagePath": "..\\images\\a.png", "imageWidth": 20, "imageHeight": 10, "shapes": []}))
    r = read_dataset("labelme", tmp_path / "ds" / "json")
    assert r.images[0].file == tmp_path / "ds" / "images" / "a.png"
    _png(tmp_path / "secret.png")  # outside: an absolute path to it must not be read
    (tmp_path / "c").mkdir()
    _png(tmp_path / "c" / "b.png")
    (tmp_path / "c" / "ann.json").write_text(json.dumps({"categories": [], "images": [
        {"id": 1, "file_name": str(tmp_path / "secret.png")}, {"id": 2, "file_name": "/x/b.png"}]}))
    with pytest.raises(ImportFormatError, match="image file .*secret.png' not found"):
        read_dataset("coco", tmp_path / "c" / "ann.json")


def test_coco_2017_layout(tmp_path: Path) -> None:
    """annotations/instances_val2017.json with the images in val2017/ (COCO's own layout)."""
    _png(tmp_path / "val2017" / "000000000139.jpg")
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "instances_val2017.json").write_text(json.dumps({
        "images": [{"id": 139, "file_name": "000000000139.jpg", "width": 20, "height": 10}],
        "categories": [{"id": 1, "name": "person"}],
        "annotations": [{"id": 1, "image_id": 139, "category_id": 1, "bbox": [1, 1, 2, 2]}]}))
    r = read_dataset("coco", tmp_path)
    assert [(im.split, im.file.parent.name, len(im.boxes)) for im in r.images] == [("val", "val2017", 1)]
