"""CVAT for images 1.1 export: store -> export cvat -> import cvat keeps classes, boxes,
masks (several rings as one group, RLE-only masks traced) and occlusion; the XML has CVAT's
structure; the reader joins polygons sharing (label, group_id)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from PIL import Image

from labeling.formats import WRITE_FORMATS, read_dataset, write_dataset
from labeling.masks import from_bitmap, to_bitmap
from labeling.records import BoxRecord, DatasetRecords, ImageRecord
from labeling.store import Store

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


def _extent(mask: dict) -> tuple[float, float, float, float]:
    xs = [v for r in mask["polygons"] for v in r[0::2]]
    ys = [v for r in mask["polygons"] for v in r[1::2]]
    return min(xs), min(ys), max(xs), max(ys)


def _records(tmp: Path) -> DatasetRecords:
    a, b = _png(tmp / "src" / "a.png"), _png(tmp / "src" / "b.png", seed=9)
    boxes_a = [
        BoxRecord("person", *_extent(TWO), occlusion="medium", mask=TWO),
        BoxRecord("staircase", 1.25, 1.5, 3.75, 3.0, occlusion="high"),
        BoxRecord("person", *_extent(ONE), occlusion="low", mask=ONE),
        BoxRecord("staircase", 5.0, 30.0, 25.0, 44.0, mask=_blob()),
        BoxRecord("person", 10.0, 10.0, 30.5, 40.125),
    ]
    return DatasetRecords(classes=["person", "staircase", "unused_class"], images=[
        ImageRecord(name="a.png", width=W, height=H, file=a, boxes=boxes_a),
        ImageRecord(name="cam 1/b&c.png", width=W, height=H, file=b, split="val",
                    boxes=[BoxRecord("person", 0.5, 0.5, 63.5, 47.5, occlusion="high")])])


def _through(tmp: Path, recs: DatasetRecords) -> tuple[DatasetRecords, DatasetRecords]:
    """(what the first store exports, what a second store holds after importing the CVAT)."""
    s1 = Store.open(tmp / "one.db")
    s1.import_records(recs, add_classes=True)
    exported = s1.export_records()
    s1.close()
    write_dataset("cvat", exported, tmp / "cvat")
    s2 = Store.open(tmp / "two.db")
    s2.import_records(read_dataset("cvat", tmp / "cvat"), add_classes=True)
    back = s2.export_records()
    s2.close()
    return exported, back


def _iou(a: dict, b: dict) -> float:
    x, y = to_bitmap(a, H, W), to_bitmap(b, H, W)
    return float((x & y).sum() / (x | y).sum())


def test_cvat_is_a_write_format() -> None:
    assert "cvat" in WRITE_FORMATS


def test_round_trip_keeps_classes_boxes_masks_and_occlusion(tmp_path: Path) -> None:
    exported, back = _through(tmp_path, _records(tmp_path))
    assert sorted(back.classes) == sorted(exported.classes)
    assert "unused_class" in back.classes  # every class is in <labels>
    want = {im.name: im for im in exported.images}
    got = {im.name: im for im in back.images}
    assert set(got) == set(want) == {"a.png", "cam 1/b&c.png"}
    for name, im in want.items():
        g = got[name]
        assert (g.width, g.height, g.split) == (im.width, im.height, im.split)
        assert len(g.boxes) == len(im.boxes)
        for wb, gb in zip(im.boxes, g.boxes, strict=True):
            assert gb.class_name == wb.class_name and gb.occlusion == wb.occlusion
            if wb.mask is None:
                assert gb.mask is None
                assert np.allclose([gb.x1, gb.y1, gb.x2, gb.y2],
                                   [wb.x1, wb.y1, wb.x2, wb.y2], atol=1e-2, rtol=0)
            elif "polygons" in wb.mask:
                assert gb.mask is not None and len(gb.mask["polygons"]) == len(wb.mask["polygons"])
                for r, q in zip(gb.mask["polygons"], wb.mask["polygons"], strict=True):
                    assert np.allclose(r, q, atol=1e-2, rtol=0)
                assert np.allclose([gb.x1, gb.y1, gb.x2, gb.y2],
                                   [wb.x1, wb.y1, wb.x2, wb.y2], atol=1e-2, rtol=0)
            else:  # RLE-only: traced polygons, the same pixels to half a pixel
                assert gb.mask is not None and _iou(gb.mask, wb.mask) > 0.9
                assert np.allclose([gb.x1, gb.y1, gb.x2, gb.y2],
                                   [wb.x1, wb.y1, wb.x2, wb.y2], atol=0.5, rtol=0)
    occ = [b.occlusion for b in got["a.png"].boxes]
    assert occ == ["medium", "high", "low", "unknown", "unknown"]


def test_written_xml_has_cvat_structure(tmp_path: Path) -> None:
    exported, _ = _through(tmp_path, _records(tmp_path))
    root = ET.parse(tmp_path / "cvat" / "annotations.xml").getroot()
    assert root.tag == "annotations" and root.findtext("version") == "1.1"
    labels = [lab.findtext("name") for lab in root.findall("meta/task/labels/label")]
    assert sorted(labels) == sorted(exported.classes)
    attr = root.find("meta/task/labels/label/attributes/attribute")
    assert attr is not None and attr.findtext("name") == "occlusion"
    images = root.findall("image")
    assert [im.get("id") for im in images] == ["0", "1"]
    a = next(im for im in images if im.get("name") == "a.png")
    assert (a.get("width"), a.get("height"), a.get("subset")) == (str(W), str(H), "Train")
    tags = [sh.tag for sh in a]  # shapes in the boxes' order: TWO's rings, a box, ONE, blob, box
    assert tags[:4] == ["polygon", "polygon", "box", "polygon"] and tags[-1] == "box"
    polys, boxes = a.findall("polygon"), a.findall("box")
    assert len(boxes) == 2 and all({"label", "xtl", "ytl", "xbr", "ybr", "occluded"} <= set(b.keys())
                                   for b in boxes)
    assert len(polys) >= 4  # two rings of TWO, ONE, and the traced blob
    first, second = polys[0], polys[1]
    assert first.get("group_id") == second.get("group_id") is not None
    assert polys[2].get("group_id") is None
    assert first.get("points") == "4,4;20,4;20,16;4,16" and first.get("occluded") == "1"
    for sh in polys + boxes:
        (occ,) = sh.findall("attribute")
        assert occ.get("name") == "occlusion" and occ.text in ("low", "medium", "high", "unknown")
    assert {b.get("occluded") for b in boxes} == {"1", "0"}
    assert (tmp_path / "cvat" / "images" / "Train" / "a.png").is_file()
    assert (tmp_path / "cvat" / "images" / "Validation" / "cam 1" / "b&c.png").is_file()


def test_reader_joins_shapes_sharing_label_and_group_id(tmp_path: Path) -> None:
    _png(tmp_path / "images" / "a.png", 20, 20)
    (tmp_path / "annotations.xml").write_text(
        '<?xml version="1.0"?>\n<annotations><version>1.1</version>'
        '<meta><task><labels><label><name>person</name></label>'
        '<label><name>staircase</name></label></labels></task></meta>'
        '<image id="0" name="a.png" width="20" height="20">'
        '<polygon label="person" occluded="1" points="1,1;5,1;5,5" group_id="3"/>'
        '<box label="person" occluded="0" xtl="1" ytl="1" xbr="3" ybr="3" group_id="3"/>'
        '<polygon label="staircase" occluded="0" points="10,10;12,10;12,12" group_id="3"/>'
        '<polygon label="person" occluded="1" points="8,8;15,8;15,18" group_id="3"/>'
        '<polygon label="person" occluded="0" points="0,0;2,0;2,2" group_id="0"/>'
        '<polygon label="person" occluded="0" points="3,3;4,3;4,4"/>'
        '</image></annotations>')
    (im,) = read_dataset("cvat", tmp_path).images
    grp, box, stair, zero, plain = im.boxes
    assert grp.mask == {"polygons": [[1.0, 1.0, 5.0, 1.0, 5.0, 5.0], [8.0, 8.0, 15.0, 8.0, 15.0, 18.0]]}
    assert (grp.x1, grp.y1, grp.x2, grp.y2) == (1.0, 1.0, 15.0, 18.0) and grp.occlusion == "high"
    assert box.mask is None and stair.class_name == "staircase"
    assert len(stair.mask["polygons"]) == 1  # another label: another instance
    assert len(zero.mask["polygons"]) == 1 and len(plain.mask["polygons"]) == 1


def test_occlusion_attribute_wins_when_it_names_a_level(tmp_path: Path) -> None:
    _png(tmp_path / "images" / "a.png", 10, 10)
    (tmp_path / "annotations.xml").write_text(
        '<annotations><version>1.1</version><image id="0" name="a.png" width="10" height="10">'
        '<box label="p" occluded="1" xtl="1" ytl="1" xbr="3" ybr="3">'
        '<attribute name="occlusion">medium</attribute></box>'
        '<box label="p" occluded="1" xtl="1" ytl="1" xbr="3" ybr="3">'
        '<attribute name="occlusion">partly</attribute></box>'
        '<box label="p" xtl="1" ytl="1" xbr="3" ybr="3"/>'
        '</image></annotations>')
    (im,) = read_dataset("cvat", tmp_path).images
    assert [b.occlusion for b in im.boxes] == ["medium", "high", "unknown"]


def test_export_job_writes_cvat(tmp_path: Path) -> None:
    from app.jobs.worker import Worker

    db = tmp_path / "s.db"
    s = Store.open(db)
    s.import_records(_records(tmp_path), add_classes=True)
    jid = s.jobs.enqueue("export", {"format": "cvat", "out_dir": str(tmp_path / "out")})
    Worker(db, worker_id="t", lease_s=10, poll_s=0.05, kinds=["export"]).run_until_idle()
    job = s.jobs.get(jid)
    s.close()
    assert job["state"] == "done", job["error"]
    back = read_dataset("cvat", tmp_path / "out")
    assert sum(len(im.boxes) for im in back.images) == 6
