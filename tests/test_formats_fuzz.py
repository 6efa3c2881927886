"""Fuzz every importer with malformed inputs: the only exception allowed out is ImportFormatError
(and, from the store, UnknownClasses / ValidationError). The format functions are called
directly, not through read_dataset's last-resort guard, so a missed check shows up here."""

from __future__ import annotations

import io
import json
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from labeling.errors import ImportFormatError, UnknownClasses, ValidationError
from labeling.formats.coco import read_coco
from labeling.formats.cvat import read_cvat
from labeling.formats.labelme import read_labelme
from labeling.formats.rgbd import read_intrinsics, read_rgbd
from labeling.formats.voc import read_voc
from labeling.formats.yolo import read_yolo
from tests.conftest import scratch_dir

FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])

json_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from([-1, 0, 1e308, "1", "a.png", "", "../x.png", "/etc/passwd"]))
json_value = st.recursive(json_leaf, lambda c: st.one_of(
    st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)), max_leaves=10)


def png(path: Path, w: int = 20, h: int = 10) -> None:
    Image.new("RGB", (w, h), (10, 20, 30)).save(path)


def paths_of(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from paths_of(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from paths_of(v, prefix + (i,))


@st.composite
def mutated_json(draw, base):
    doc = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 3))):
        paths = list(paths_of(doc))
        p = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["replace", "delete", "replace"]))
        if not p:
            doc = draw(json_value)
            continue
        parent = doc
        for k in p[:-1]:
            parent = parent[k]
        if op == "delete":
            del parent[p[-1]]
        else:
            parent[p[-1]] = draw(json_value)
        if not isinstance(doc, dict | list):
            break
    text = json.dumps(doc)
    if draw(st.booleans()) and len(text) > 2:
        text = text[: draw(st.integers(0, len(text) - 1))]  # truncation
    return text


def only_format_errors(fn, *args, store_check: bool = True, **kw) -> None:
    try:
        recs = fn(*args, **kw)
    except ImportFormatError:
        return
    if store_check:
        from labeling.store import Store

        s = Store.memory()
        try:
            s.import_records(recs, add_classes=True)
        except (UnknownClasses, ValidationError):
            pass
        finally:
            s.close()


COCO_BASE = {
    "images": [{"id": 1, "file_name": "a.png", "width": 20, "height": 10},
               {"id": 2, "file_name": "b.png"}],
    "categories": [{"id": 1, "name": "person"}, {"id": 2, "name": "staircase"}],
    "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5], "iscrowd": 0},
                    {"id": 2, "image_id": 2, "category_id": 2, "bbox": [0.5, 2, 3, 4],
                     "score": 0.5, "attributes": {"occlusion": "low"}}],
}


@FUZZ
@given(text=mutated_json(COCO_BASE))
def test_fuzz_coco(tmp_path_factory, text: str) -> None:
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        png(d / "a.png")
        png(d / "b.png", 7, 9)
        (d / "ann.json").write_text(text)
        only_format_errors(read_coco, d / "ann.json")


def _outcome(path: Path):
    """read_coco's result in comparable form: the records as tuples, or the error text."""
    try:
        recs = read_coco(path)
    except ImportFormatError as e:
        return ("error", str(e))
    return ("ok", recs.classes, [
        (im.name, im.width, im.height, str(im.file), im.split,
         [(b.class_name, float(b.x1), float(b.y1), float(b.x2), float(b.y2), b.occlusion,
           b.score, b.source) for b in im.boxes]) for im in recs.images])


@FUZZ
@given(text=mutated_json(COCO_BASE))
def test_coco_typed_decode_agrees_with_plain_json(tmp_path_factory, text: str) -> None:
    """The msgspec fast path and the json.loads path give the same records, or the same
    error, for any input (the fast path hands whatever it does not take to the plain one)."""
    import labeling.formats.coco as coco

    assert coco._DECODER is not None  # installed with viser; else this test compares nothing
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        png(d / "a.png")
        png(d / "b.png", 7, 9)
        (d / "ann.json").write_text(text)
        fast = _outcome(d / "ann.json")
        saved, coco._DECODER = coco._DECODER, None
        try:
            plain = _outcome(d / "ann.json")
        finally:
            coco._DECODER = saved
    assert fast == plain


def test_coco_typed_decode_takes_the_common_file() -> None:
    """The base document goes through the typed decode (not only through the fallback)."""
    import labeling.formats.coco as coco

    doc = coco._DECODER.decode(json.dumps(COCO_BASE).encode())
    assert [a.bbox for a in doc.annotations] == [(1.0, 1.0, 5.0, 5.0), (0.5, 2.0, 3.0, 4.0)]
    assert doc.annotations[1].score == 0.5 and doc.annotations[0].score is coco.msgspec.UNSET


LABELME_BASE = {"version": "5.4.1", "flags": {}, "imagePath": "a.png", "imageData": None,
                "imageWidth": 20, "imageHeight": 10,
                "shapes": [{"label": "person", "points": [[1, 1], [5, 6]], "shape_type": "rectangle"},
                           {"label": "staircase", "points": [[1, 1], [5, 6], [3, 9]],
                            "shape_type": "polygon"},
                           {"label": "x", "points": [[1, 1], [3, 3]], "shape_type": "circle"}]}


@FUZZ
@given(text=mutated_json(LABELME_BASE))
def test_fuzz_labelme(tmp_path_factory, text: str) -> None:
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        png(d / "a.png")
        (d / "a.json").write_text(text)
        only_format_errors(read_labelme, d)


VOC_XML = """<annotation><folder>x</folder><filename>a.png</filename>
<size><width>20</width><height>10</height><depth>3</depth></size>
<object><name>person</name><occluded>0</occluded><bndbox><xmin>1</xmin><ymin>2</ymin><xmax>5</xmax><ymax>7</ymax></bndbox></object>
<object><name>staircase</name><bndbox><xmin>0.5</xmin><ymin>0</ymin><xmax>20</xmax><ymax>10</ymax></bndbox></object>
</annotation>"""

xml_junk = st.sampled_from(["", "nan", "inf", "-5", "1e9", "abc", "<", "&amp;", "0", "20.5",
                            "<object/>", "<bndbox></bndbox>", "\x00", "é", "<!DOCTYPE x>"])


@st.composite
def mutated_xml(draw, base: str = VOC_XML):
    import re

    text = base
    for _ in range(draw(st.integers(1, 3))):
        spans = [m.span(1) for m in re.finditer(r">([^<]*)<", text)]
        tags = [m.span() for m in re.finditer(r"<[^>]+>", text)]
        op = draw(st.sampled_from(["text", "text", "droptag", "truncate", "insert"]))
        if op == "text" and spans:
            a, b = draw(st.sampled_from(spans))
            text = text[:a] + draw(xml_junk) + text[b:]
        elif op == "droptag" and tags:
            a, b = draw(st.sampled_from(tags))
            text = text[:a] + text[b:]
        elif op == "truncate":
            text = text[: draw(st.integers(0, len(text)))]
        else:
            k = draw(st.integers(0, len(text)))
            text = text[:k] + draw(xml_junk) + text[k:]
    return text


@FUZZ
@given(text=mutated_xml())
def test_fuzz_voc(tmp_path_factory, text: str) -> None:
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        (d / "Annotations").mkdir()
        (d / "JPEGImages").mkdir()
        png(d / "JPEGImages" / "a.png")
        (d / "Annotations" / "a.xml").write_text(text, encoding="utf-8", errors="surrogateescape")
        only_format_errors(read_voc, d)


yolo_token = st.sampled_from(["0", "1", "2", "-1", "0.5", "0.1", "1.5", "nan", "inf", "-inf",
                              "1e400", "x", "0x10", "", "0.99", "3.0"])
yolo_line = st.lists(yolo_token, min_size=0, max_size=9).map(" ".join)
yaml_text = st.sampled_from([
    "names: [person, staircase]\n", "names: {0: person, 1: staircase}\n", "names: 3\n",
    "names: []\n", "names: {0: a, 2: b}\n", "names: [person, null]\n", "nc: 5\nnames: [a]\n",
    "names: [a, b]\nnc: 2\n", ":\n  - [", "names:\n  x: a\n", "- a\n- b\n", "names: [[a], b]\n",
    "names: {a: person}\n", "\x00\x01", "names: [true, 1.5]\n"])


@FUZZ
@given(lines=st.lists(yolo_line, max_size=5), yml=yaml_text, layout=st.sampled_from(["ultra", "darknet"]),
       orphan=st.booleans())
def test_fuzz_yolo(tmp_path_factory, lines: list[str], yml: str, layout: str, orphan: bool) -> None:
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        if layout == "ultra":
            (d / "images" / "train").mkdir(parents=True)
            (d / "labels" / "train").mkdir(parents=True)
            png(d / "images" / "train" / "a.png")
            (d / "labels" / "train" / "a.txt").write_text("\n".join(lines))
            (d / "data.yaml").write_text(yml, errors="surrogateescape")
            if orphan:
                (d / "labels" / "train" / "zz.txt").write_text("0 0.5 0.5 0.1 0.1\n")
        else:
            (d / "obj_train_data").mkdir()
            png(d / "obj_train_data" / "a.png")
            (d / "obj_train_data" / "a.txt").write_text("\n".join(lines))
            (d / "obj.names").write_text("person\nstaircase\n")
            (d / "train.txt").write_text("data/obj_train_data/a.png\n" + ("data/missing.png\n" if orphan else ""))
            (d / "obj.data").write_text("classes = 2\ntrain = data/train.txt\nnames = data/obj.names\n")
        only_format_errors(read_yolo, d)


tum_line = st.lists(st.sampled_from(["1.00", "1.01", "1.5", "nan", "x", "rgb/a.png", "depth/a.png",
                                     "../a.png", "#", "2.0", "depth/missing.png"]),
                    max_size=3).map(" ".join)


@FUZZ
@given(rgb=st.lists(tum_line, max_size=4), depth=st.lists(tum_line, max_size=4),
       intr=mutated_json({"width": 20, "height": 10, "intrinsic_matrix": [5, 0, 0, 0, 5, 0, 10, 5, 1]}),
       depth_kind=st.sampled_from(["u16", "u8", "f32", "rgb"]))
def test_fuzz_rgbd(tmp_path_factory, rgb: list[str], depth: list[str], intr: str, depth_kind: str) -> None:
    import numpy as np

    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        (d / "rgb").mkdir()
        (d / "depth").mkdir()
        png(d / "rgb" / "a.png")
        arr = {"u16": np.full((10, 20), 1000, np.uint16), "u8": np.full((10, 20), 10, np.uint8),
               "f32": np.full((10, 20), 1.5, np.float32), "rgb": np.zeros((10, 20, 3), np.uint8)}[depth_kind]
        if depth_kind == "f32":
            Image.fromarray(arr, mode="F").save(d / "depth" / "a.tif")
            (d / "depth" / "a.png").write_bytes((d / "depth" / "a.tif").read_bytes())
        else:
            Image.fromarray(arr).save(d / "depth" / "a.png")
        (d / "rgb.txt").write_text("\n".join(rgb))
        (d / "depth.txt").write_text("\n".join(depth))
        (d / "intr.json").write_text(intr)
        only_format_errors(read_rgbd, d, intrinsics=d / "intr.json")
        try:
            read_intrinsics(d / "intr.json")
        except ImportFormatError:
            pass


@FUZZ
@given(data=st.binary(max_size=64), kind=st.sampled_from(["coco", "voc", "labelme"]))
def test_fuzz_binary_garbage(tmp_path_factory, data: bytes, kind: str) -> None:
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        if kind == "coco":
            (d / "a.json").write_bytes(data)
            only_format_errors(read_coco, d / "a.json")
        elif kind == "labelme":
            (d / "a.json").write_bytes(data)
            only_format_errors(read_labelme, d)
        else:
            (d / "a.xml").write_bytes(data)
            only_format_errors(read_voc, d)


@FUZZ
@given(data=st.binary(min_size=0, max_size=200))
def test_fuzz_broken_image_files(tmp_path_factory, data: bytes) -> None:
    """An image file that is not an image (or is truncated) is a format error, not a crash."""
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        buf = io.BytesIO()
        Image.new("RGB", (8, 8)).save(buf, format="PNG")
        (d / "a.png").write_bytes(buf.getvalue()[: len(data) % 60] + data)
        (d / "ann.json").write_text(json.dumps({"images": [{"id": 1, "file_name": "a.png"}],
                                                "categories": [], "annotations": []}))
        only_format_errors(read_coco, d / "ann.json")


CVAT_XML = """<annotations><version>1.1</version><meta><task><labels><label><name>person</name></label>
</labels></task></meta><image id="0" name="a.png" width="20" height="10" subset="Train">
<box label="person" occluded="1" xtl="1" ytl="2" xbr="5" ybr="7" rotation="10"></box>
<polygon label="staircase" points="1,2;3,4;6,5"/><points label="person" points="1,2"/></image></annotations>"""


@FUZZ
@given(text=mutated_xml(CVAT_XML))
def test_fuzz_cvat(tmp_path_factory, text: str) -> None:
    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        png(d / "a.png")
        (d / "annotations.xml").write_text(text, encoding="utf-8", errors="surrogateescape")
        only_format_errors(read_cvat, d / "annotations.xml")


entry_name = st.sampled_from(["ok.txt", "a/b.png", "../x", "a/../../x", "/abs", "C:/x", "..\\x",
                              "./fine.txt", "dir/", "a//b", "..", "~/x"])


@FUZZ
@given(names=st.lists(entry_name, min_size=1, max_size=4, unique=True),
       fmt=st.sampled_from(["coco", "yolo"]))
def test_fuzz_zip_entries(tmp_path_factory, names: list[str], fmt: str) -> None:
    """Whatever the entry names, nothing lands outside the target and only format errors escape."""
    import zipfile

    from labeling.formats import read_dataset
    from labeling.formats.archive import extract_zip

    with scratch_dir(tmp_path_factory) as d:
        d = Path(d)
        z = d / "x.zip"
        with zipfile.ZipFile(z, "w") as zf:
            for n in names:
                info = zipfile.ZipInfo("tmp")
                info.filename = n
                zf.writestr(info, b"data")
        target = d / "a" / "b" / "target"
        try:
            extract_zip(z, target)
        except ImportFormatError:
            pass
        outside = [p for p in d.rglob("*") if p != z and target not in p.parents and p != target
                   and p not in target.parents]
        assert outside == []
        try:
            read_dataset(fmt, z)
        except ImportFormatError:
            pass
        assert not Path("/abs").exists()
