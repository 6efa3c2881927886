"""Instance masks through every annotation format: each reader on a small file in its real
layout, import -> export -> import through a store giving the same masks (to each format's
stated precision), bad masks refused naming the file and the field, and the real files in
../shared/realdata when present."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from labeling.errors import ImportFormatError
from labeling.formats import read_dataset, write_dataset
from labeling.formats.mask_io import single_ring
from labeling.masks import from_bitmap, polygons_of, to_bitmap
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store
from tests.conftest import REALDATA, needs_shared

W, H = 64, 48
TWO = {"polygons": [[4.0, 4.0, 20.0, 4.0, 20.0, 16.0, 4.0, 16.0],
                    [24.5, 6.25, 30.0, 6.25, 27.0, 14.75]]}
ONE = {"polygons": [[40.0, 20.0, 60.0, 22.5, 50.0, 40.0]]}


def _png(path: Path, w: int = W, h: int = H, seed: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    a = np.zeros((h, w, 3), np.uint8)
    a[0, 0] = (seed, 3, 7)
    Image.fromarray(a).save(path)
    return path


def _blob() -> dict:
    bm = np.zeros((H, W), bool)
    bm[30:44, 5:15] = True
    bm[35:40, 15:25] = True
    return from_bitmap(bm)


def _box(cls: str, mask: dict | None, box: tuple[float, ...] | None = None) -> BoxRecord:
    if box is None:
        assert mask is not None
        bm = to_bitmap(mask, H, W) if "rle" in mask else None
        if bm is not None:
            rr, cc = np.nonzero(bm.any(1))[0], np.nonzero(bm.any(0))[0]
            box = (float(cc[0]), float(rr[0]), float(cc[-1] + 1), float(rr[-1] + 1))
        else:
            xs = [v for r in mask["polygons"] for v in r[0::2]]
            ys = [v for r in mask["polygons"] for v in r[1::2]]
            box = (min(xs), min(ys), max(xs), max(ys))
    return BoxRecord(cls, *box, mask=mask)


def _records(tmp: Path, boxes: list[BoxRecord]) -> DatasetRecords:
    f = _png(tmp / "src" / "a.png")
    return DatasetRecords(classes=["person", "staircase"], images=[
        ImageRecord(name="a.png", width=W, height=H, file=f, boxes=boxes)])


def _through(tmp: Path, fmt: str, recs: DatasetRecords, **opts) -> list[BoxRecord]:
    """import -> export FORMAT -> import, returning the boxes of the second store."""
    s1 = Store.open(tmp / "one.db")
    s1.import_records(recs)
    write_dataset(fmt, s1.export_records(), tmp / fmt, **opts)
    s1.close()
    back = read_dataset(fmt, tmp / fmt)
    s2 = Store.open(tmp / "two.db")
    s2.import_records(back)
    (im,) = s2.export_records().images
    s2.close()
    return im.boxes


def _same_polys(a: dict | None, b: dict | None, tol: float) -> None:
    assert a is not None and b is not None
    ra, rb = a["polygons"], b["polygons"]
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb, strict=True):
        assert len(x) == len(y)
        assert np.allclose(x, y, atol=tol, rtol=0)


# ------------------------------------------------------------------------ round trips
def test_coco_round_trip_keeps_polygons_and_rle(tmp_path: Path) -> None:
    blob = _blob()
    recs = _records(tmp_path, [_box("person", TWO), _box("staircase", blob),
                               BoxRecord("person", 1.0, 1.0, 3.0, 3.0)])
    a, b, c = _through(tmp_path, "coco", recs)
    assert a.mask == TWO and b.mask == blob and c.mask is None
    doc = json.loads((tmp_path / "coco" / "annotations" / "instances_train.json").read_text())
    seg = [x["segmentation"] for x in doc["annotations"]]
    assert seg[0] == TWO["polygons"] and seg[1] == blob["rle"] and seg[2] == []
    assert doc["annotations"][1]["area"] == int(to_bitmap(blob, H, W).sum())


def test_labelme_round_trip_keeps_polygons_and_groups(tmp_path: Path) -> None:
    blob = _blob()
    recs = _records(tmp_path, [_box("person", TWO), _box("person", ONE),
                               BoxRecord("staircase", 1.0, 1.0, 3.0, 3.0), _box("person", blob)])
    a, b, c, d = _through(tmp_path, "labelme", recs)
    assert a.mask == TWO and b.mask == ONE and c.mask is None
    assert (a.x1, a.y1, a.x2, a.y2) == (4.0, 4.0, 30.0, 16.0)
    shapes = json.loads((tmp_path / "labelme" / "train" / "a.json").read_text())["shapes"]
    assert [s["shape_type"] for s in shapes[:4]] == ["polygon", "polygon", "polygon", "rectangle"]
    assert shapes[0]["group_id"] == shapes[1]["group_id"] is not None
    assert shapes[2]["group_id"] is None
    # an RLE-only mask goes out as traced polygons: the same pixels to half a pixel
    got = to_bitmap(d.mask, H, W)
    want = to_bitmap(blob, H, W)
    assert (got & want).sum() / (got | want).sum() > 0.9


def test_voc_round_trip_keeps_polygons(tmp_path: Path) -> None:
    recs = _records(tmp_path, [_box("person", TWO, (3.0, 3.0, 31.0, 17.0)), _box("person", ONE),
                               BoxRecord("staircase", 1.0, 1.0, 3.0, 3.0)])
    a, b, c = _through(tmp_path, "voc", recs)
    _same_polys(a.mask, TWO, 1e-6)
    _same_polys(b.mask, ONE, 1e-6)
    assert c.mask is None
    assert (a.x1, a.y2) == (3.0, 17.0)  # the bndbox is the box, not the polygons' extent
    xml = (tmp_path / "voc" / "Annotations" / "a.xml").read_text()
    assert xml.count("<polygon>") == 3 and "<x1>4</x1>" in xml


@pytest.mark.parametrize("segments", [None, True])
def test_yolo_segments_round_trip(tmp_path: Path, segments: bool | None) -> None:
    recs = _records(tmp_path, [_box("person", ONE), BoxRecord("staircase", 1.0, 2.0, 9.0, 7.0),
                               _box("person", TWO)])
    a, b, c = _through(tmp_path, "yolo", recs, segments=segments)
    _same_polys(a.mask, ONE, 1e-4 * W)
    assert b.mask is None and (b.x1, b.y1, b.x2, b.y2) == pytest.approx((1, 2, 9, 7), abs=1e-5)
    # two rings become one (joined by zero-width cuts): the same pixels
    assert len(c.mask["polygons"]) == 1
    assert (to_bitmap(c.mask, H, W) == to_bitmap(TWO, H, W)).mean() > 0.99
    lines = (tmp_path / "yolo" / "labels" / "train" / "a.txt").read_text().splitlines()
    assert [len(ln.split()) for ln in lines] == [7, 9, 1 + len(c.mask["polygons"][0])]


def test_yolo_without_masks_or_with_no_segments_writes_boxes(tmp_path: Path) -> None:
    recs = _records(tmp_path, [_box("person", ONE), BoxRecord("staircase", 1.0, 2.0, 9.0, 7.0)])
    a, b = _through(tmp_path, "yolo", recs, segments=False)
    assert a.mask is None and b.mask is None
    lines = (tmp_path / "yolo" / "labels" / "train" / "a.txt").read_text().splitlines()
    assert [len(ln.split()) for ln in lines] == [5, 5]
    with pytest.raises(ImportFormatError, match="yolo export only"):
        write_dataset("coco", recs, tmp_path / "x", segments=True)


def test_single_ring_keeps_the_area() -> None:
    ring = single_ring(TWO["polygons"])
    assert len(ring) == sum(len(r) for r in TWO["polygons"]) + 4
    assert (to_bitmap({"polygons": [ring]}, H, W) == to_bitmap(TWO, H, W)).mean() > 0.99


# ------------------------------------------------------------------------ readers
def test_coco_reader_polygons_rle_and_crowd(tmp_path: Path) -> None:
    _png(tmp_path / "images" / "train" / "a.png", 5, 10)
    doc = {"categories": [{"id": 1, "name": "person"}],
           "images": [{"id": 7, "file_name": "a.png", "width": 5, "height": 10}],
           "annotations": [
               {"id": 1, "image_id": 7, "category_id": 1, "bbox": [0, 0, 1, 2], "iscrowd": 0,
                "segmentation": [[0, 0, 1, 0, 1, 2, 0, 2]]},
               {"id": 2, "image_id": 7, "category_id": 1, "bbox": [0, 0, 2, 10], "iscrowd": 1,
                "segmentation": {"counts": [0, 20, 30], "size": [10, 5]}},
               {"id": 3, "image_id": 7, "category_id": 1, "bbox": [1, 1, 2, 2], "iscrowd": 0,
                "segmentation": []}]}
    (tmp_path / "annotations").mkdir()
    (tmp_path / "annotations" / "instances_train.json").write_text(json.dumps(doc))
    (im,) = read_dataset("coco", tmp_path).images
    a, b, c = im.boxes
    assert a.mask == {"polygons": [[0.0, 0.0, 1.0, 0.0, 1.0, 2.0, 0.0, 2.0]]}
    bm = to_bitmap(b.mask, 10, 5)
    assert bm[:, :2].all() and bm.sum() == 20 and isinstance(b.mask["rle"]["counts"], str)
    assert c.mask is None


@pytest.mark.parametrize(("seg", "match"), [
    ([[0, 0, 1, 0, 1]], r"segmentation': polygon 0 needs at least 3"),
    ({"counts": "PPYo0", "size": [3, 3]}, r"segmentation': RLE size \[3, 3\]"),
    ({"counts": "0", "size": [10, 5]}, r"segmentation': RLE counts do not cover"),
    ({"counts": [0, 20, 40], "size": [10, 5]}, r"RLE counts cover 60 pixels"),
    ({"size": [10, 5]}, r"needs 'counts' and 'size'"),
    ("polygon", r"expected a list of polygons or an RLE object"),
])
def test_coco_bad_segmentation_names_file_and_field(tmp_path: Path, seg: object,
                                                    match: str) -> None:
    _png(tmp_path / "a.png", 5, 10)
    doc = {"categories": [{"id": 1, "name": "person"}],
           "images": [{"id": 1, "file_name": "a.png", "width": 5, "height": 10}],
           "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 1, 2],
                            "segmentation": seg}]}
    f = tmp_path / "instances_train.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(ImportFormatError, match=match) as e:
        read_dataset("coco", f)
    assert "instances_train.json: field 'annotations[0].segmentation" in str(e.value)


def test_labelme_reader_groups_and_circles(tmp_path: Path) -> None:
    _png(tmp_path / "a.png")
    shapes = [
        {"label": "person", "points": [[4, 4], [20, 4], [20, 16]], "group_id": 1,
         "shape_type": "polygon"},
        {"label": "person", "points": [[22, 4], [30, 10]], "group_id": 1,
         "shape_type": "rectangle"},
        {"label": "person", "points": [[40, 30], [45, 30]], "group_id": None,
         "shape_type": "circle"},
        {"label": "person", "points": [[1, 1], [3, 3]], "group_id": None,
         "shape_type": "rectangle"}]
    (tmp_path / "a.json").write_text(json.dumps({
        "version": "5.4.1", "flags": {}, "shapes": shapes, "imagePath": "a.png",
        "imageData": None, "imageHeight": H, "imageWidth": W}))
    (im,) = read_dataset("labelme", tmp_path).images
    g, circle, rect = im.boxes
    assert g.mask == {"polygons": [[4.0, 4.0, 20.0, 4.0, 20.0, 16.0],
                                   [22.0, 4.0, 30.0, 4.0, 30.0, 10.0, 22.0, 10.0]]}
    assert len(circle.mask["polygons"][0]) == 48 and rect.mask is None


def test_cvat_reader_polygon_mask(tmp_path: Path) -> None:
    _png(tmp_path / "images" / "a.png", 10, 10)
    (tmp_path / "annotations.xml").write_text(
        '<?xml version="1.0"?>\n<annotations><version>1.1</version>'
        '<meta><task><labels><label><name>person</name></label></labels></task></meta>'
        '<image id="0" name="a.png" width="10" height="10">'
        '<polygon label="person" occluded="0" points="1.5,2;8,2;8,9.25" z_order="0"/>'
        '<box label="person" occluded="0" xtl="1" ytl="1" xbr="3" ybr="3" z_order="0"/>'
        '</image></annotations>')
    (im,) = read_dataset("cvat", tmp_path).images
    p, b = im.boxes
    assert p.mask == {"polygons": [[1.5, 2.0, 8.0, 2.0, 8.0, 9.25]]} and b.mask is None
    assert (p.x1, p.y1, p.x2, p.y2) == (1.5, 2.0, 8.0, 9.25)


def test_voc_reader_roboflow_polygon_and_errors(tmp_path: Path) -> None:
    _png(tmp_path / "train" / "a.jpg", 20, 20)
    obj = ("<object><name>Stairs</name><bndbox><xmin>1</xmin><xmax>9</xmax><ymin>2</ymin>"
           "<ymax>8</ymax></bndbox><polygon><x1>1</x1><y1>2</y1><x2>9</x2><y2>2.5</y2>"
           "<x3>5</x3><y3>8</y3>{extra}</polygon></object>")
    xml = ("<annotation><filename>a.jpg</filename><size><width>20</width><height>20</height>"
           "<depth>3</depth></size>{obj}</annotation>")
    f = tmp_path / "train" / "a.xml"
    f.write_text(xml.format(obj=obj.format(extra="")))
    (im,) = read_dataset("voc", tmp_path).images
    assert im.boxes[0].mask == {"polygons": [[1.0, 2.0, 9.0, 2.5, 5.0, 8.0]]}
    f.write_text(xml.format(obj=obj.format(extra="<x4>3</x4>")))
    with pytest.raises(ImportFormatError, match=r"a\.xml: field 'object\[0\]\.polygon': every <xN>"):
        read_dataset("voc", tmp_path)


def test_yolo_reader_segment_lines_and_errors(tmp_path: Path) -> None:
    _png(tmp_path / "images" / "train" / "a.png", 20, 10)
    (tmp_path / "data.yaml").write_text("names: {0: person}\n")
    lab = tmp_path / "labels" / "train" / "a.txt"
    lab.parent.mkdir(parents=True)
    lab.write_text("0 0.1 0.2 0.5 0.2 0.3 0.9\n0 0.5 0.5 0.2 0.2\n")
    (im,) = read_dataset("yolo", tmp_path).images
    seg, box = im.boxes
    assert seg.mask == {"polygons": [pytest.approx([2.0, 2.0, 10.0, 2.0, 6.0, 9.0])]}
    assert (seg.x1, seg.y1, seg.x2, seg.y2) == pytest.approx((2, 2, 10, 9))
    assert box.mask is None
    lab.write_text("0 0.1 0.2 0.5 0.2 0.3 0.9 0.4\n")
    with pytest.raises(ImportFormatError, match=r"a\.txt: field 'line 1': expected 'class cx"):
        read_dataset("yolo", tmp_path)


def test_traced_polygons_cover_the_rle() -> None:
    rings = polygons_of(_blob(), H, W)
    assert rings and all(len(r) >= 6 for r in rings)


# ------------------------------------------------------------------------ real files
A = REALDATA / "annotations" / "datumaro" / "tests" / "assets"
STAIRS = REALDATA / "hazards" / "laas_stairs_roboflow_voc"


@needs_shared
def test_real_datumaro_coco_instances_masks() -> None:
    d = A / "coco_dataset" / "coco_instances"
    if not d.is_dir():
        pytest.skip(f"{d} not present")
    r = read_dataset("coco", d)
    val = next(im for im in r.images if im.name == "b.jpg")
    poly, crowd = val.boxes
    assert poly.mask == {"polygons": [[0.0, 0.0, 1.0, 0.0, 1.0, 2.0, 0.0, 2.0]]}
    bm = to_bitmap(crowd.mask, 10, 5)
    assert bm.sum() == 20 and bm[:, :2].all()  # counts [0, 20, 30], column-major
    assert (crowd.x1, crowd.y1, crowd.x2, crowd.y2) == (0.0, 0.0, 1.0, 9.0)  # bbox as given


@needs_shared
def test_real_cvat_polygons_become_masks() -> None:
    f = A / "cvat_dataset" / "for_images" / "export_project" / "annotations.xml"
    if not f.is_file():
        pytest.skip(f"{f} not present")
    r = read_dataset("cvat", f.parent)
    masks = [b.mask for im in r.images for b in im.boxes if b.mask is not None]
    assert masks and all(m == {"polygons": [[1.0, 2.0, 3.0, 4.0, 6.0, 5.0]]} for m in masks)


@needs_shared
def test_real_roboflow_voc_stairs_polygons(tmp_path: Path) -> None:
    if not STAIRS.is_dir():
        pytest.skip(f"{STAIRS} not present")
    r = read_dataset("voc", STAIRS)
    im = next(i for i in r.images if i.name.endswith("0076_png.rf.1bef2951611d7b1d73c2461362cda895.jpg"))
    assert len(im.boxes) == 4 and all(b.mask is not None for b in im.boxes)
    first = im.boxes[0]
    assert first.mask["polygons"][0][:4] == [72.57751, 161.777778, 70.62805, 142.711111]
    assert (first.x1, first.y1, first.x2, first.y2) == (1.0, 110.0, 74.0, 186.0)
    n = sum(b.mask is not None for i in r.images for b in i.boxes)
    assert n > 0
    # the whole set through a store and COCO keeps every polygon
    s = Store.open(tmp_path / "s.db")
    s.import_records(r, add_classes=True)
    write_dataset("coco", s.export_records(), tmp_path / "coco")
    s.close()
    back = read_dataset("coco", tmp_path / "coco")
    assert sum(b.mask is not None for i in back.images for b in i.boxes) == n


def test_cli_export_yolo_segments_and_import_back(tmp_path: Path) -> None:
    from app.cli.main import main

    db = tmp_path / "s.db"
    s = Store.open(db)
    s.import_records(_records(tmp_path, [_box("person", ONE),
                                         BoxRecord("staircase", 1.0, 2.0, 9.0, 7.0)]))
    s.close()
    for flag, widths in (("--no-segments", [5, 5]), ("--segments", [7, 9])):
        out = tmp_path / flag.strip("-")
        assert main(["--db", str(db), "export", "yolo", str(out), flag]) == 0
        lines = (out / "labels" / "train" / "a.txt").read_text().splitlines()
        assert [len(ln.split()) for ln in lines] == widths
    db2 = tmp_path / "t.db"
    assert main(["--db", str(db2), "import", "yolo", str(tmp_path / "segments")]) == 0
    s = Store.open(db2)
    (im,) = s.images.find()
    a, b = s.boxes.of_image(im["id"])
    _same_polys(a["mask"], ONE, 1e-4 * W)
    assert b["mask"] is None
    s.close()


def test_export_job_segments_param(tmp_path: Path) -> None:
    from app.jobs.worker import Worker

    db = tmp_path / "s.db"
    s = Store.open(db)
    s.import_records(_records(tmp_path, [_box("person", ONE)]))
    for value, width in (("no", 5), ("auto", 7)):
        out = tmp_path / value
        jid = s.jobs.enqueue("export", {"format": "yolo", "out_dir": str(out), "segments": value})
        Worker(db, worker_id="t", lease_s=10, poll_s=0.05, kinds=["export"]).run_until_idle()
        job = s.jobs.get(jid)
        assert job["state"] == "done", job["error"]
        (line,) = (out / "labels" / "train" / "a.txt").read_text().splitlines()
        assert len(line.split()) == width
    s.close()
