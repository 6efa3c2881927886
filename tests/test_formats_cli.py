"""`hazardnav import ...` / `hazardnav export ...` in-process: store contents, one-line errors,
and a malformed file leaving the store exactly as it was."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from app.cli.main import main
from labeling.store import Store
from tests.conftest import REALDATA, needs_shared

A = REALDATA / "annotations" / "datumaro" / "tests" / "assets"


def _coco(tmp: Path, anns: list, images=None, cats=None) -> Path:
    d = tmp / "coco"
    (d / "img").mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (20, 10), (1, 2, 3)).save(d / "img" / "a.png")
    Image.new("RGB", (20, 10), (4, 5, 6)).save(d / "img" / "b.png")
    doc = {"images": images or [{"id": 1, "file_name": "a.png", "width": 20, "height": 10},
                                {"id": 2, "file_name": "b.png", "width": 20, "height": 10}],
           "categories": cats or [{"id": 1, "name": "person"}, {"id": 2, "name": "staircase"}],
           "annotations": anns}
    (d / "ann.json").write_text(json.dumps(doc))
    return d


def _counts(db: Path) -> tuple:
    s = Store.open(db)
    try:
        t = s.info()["tables"]
        return t["images"], t["boxes"], t["classes"]
    finally:
        s.close()


def test_import_coco_then_export_every_format(tmp_path: Path, capsys) -> None:
    db = tmp_path / "h.db"
    d = _coco(tmp_path, [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5]},
                         {"id": 2, "image_id": 2, "category_id": 2, "bbox": [0, 0, 20, 10]}])
    rc = main(["--db", str(db), "import", "coco", str(d / "ann.json"), "--images", str(d / "img"),
               "--split", "val"])
    assert rc == 0
    assert "imported 2 images" in capsys.readouterr().out
    assert _counts(db) == (2, 2, 8)
    s = Store.open(db)
    assert {i["split"] for i in s.images.find()} == {"val"}
    s.close()
    for fmt in ("coco", "yolo", "voc", "labelme"):
        assert main(["--db", str(db), "export", fmt, str(tmp_path / fmt), "--split", "val"]) == 0
        db2 = tmp_path / f"{fmt}.db"
        assert main(["--db", str(db2), "import", fmt, str(tmp_path / fmt / "annotations")
                     if fmt == "coco" else str(tmp_path / fmt)]) == 0
        assert _counts(db2) == (2, 2, 8)


@pytest.mark.parametrize("anns,match", [
    ([{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5]}],
     r"ann\.json: field 'annotations\[1\]\.bbox': expected 4 numbers, got 3"),
    ([{"id": 1, "image_id": 1, "category_id": 1, "bbox": [15, 1, 10, 5]}],
     r"field 'annotations\[1\]\.bbox': box \(15, 1, 25, 6\) lies outside the 20x10 image"),
    ([{"id": 1, "image_id": 9, "category_id": 1, "bbox": [1, 1, 5, 5]}],
     r"field 'annotations\[1\]\.image_id': no image with id 9"),
    ([{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, "2", 5, 5]}],
     r"field 'annotations\[1\]\.bbox\[1\]': expected a number, got string"),
])
def test_malformed_coco_is_one_line_and_changes_nothing(tmp_path: Path, capsys, anns, match) -> None:
    db = tmp_path / "h.db"
    ok = _coco(tmp_path / "ok", [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5]}])
    assert main(["--db", str(db), "import", "coco", str(ok / "ann.json"), "--images", str(ok / "img")]) == 0
    before = _counts(db)
    capsys.readouterr()
    bad = _coco(tmp_path / "bad", [{"id": 5, "image_id": 2, "category_id": 2, "bbox": [0, 0, 3, 3]}] + anns)
    rc = main(["--db", str(db), "import", "coco", str(bad / "ann.json"), "--images", str(bad / "img")])
    err = capsys.readouterr().err
    assert rc == 1
    lines = [ln for ln in err.splitlines() if ln.startswith("Error")]
    assert len(lines) == 1 and "Traceback" not in err
    import re

    assert re.search(match, lines[0]), lines[0]
    assert _counts(db) == before


def test_missing_image_file_is_named(tmp_path: Path, capsys) -> None:
    db = tmp_path / "h.db"
    d = _coco(tmp_path, [], images=[{"id": 1, "file_name": "nope.png", "width": 4, "height": 4}])
    assert main(["--db", str(db), "import", "coco", str(d / "ann.json"), "--images", str(d / "img")]) == 1
    assert "field 'images[0].file_name': image file 'nope.png' not found" in capsys.readouterr().err


def test_unknown_classes_refused_then_added(tmp_path: Path, capsys) -> None:
    db = tmp_path / "h.db"
    d = _coco(tmp_path, [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5]}],
              cats=[{"id": 1, "name": "wet_floor"}])
    args = ["--db", str(db), "import", "coco", str(d / "ann.json"), "--images", str(d / "img")]
    assert main(args) == 1
    assert "wet_floor" in capsys.readouterr().err
    assert _counts(db) == (0, 0, 8)
    assert main(args + ["--add-classes"]) == 0
    assert _counts(db) == (2, 1, 9)
    assert main(args + ["--add-classes"]) == 0  # re-import of the same files is a no-op
    assert _counts(db) == (2, 1, 9)


def test_store_validation_error_rolls_back(tmp_path: Path, capsys) -> None:
    """The annotation claims a size the image does not have: the store refuses, nothing stays."""
    db = tmp_path / "h.db"
    d = _coco(tmp_path, [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5]}],
              images=[{"id": 1, "file_name": "a.png", "width": 20, "height": 10},
                      {"id": 2, "file_name": "b.png", "width": 30, "height": 10}])
    assert main(["--db", str(db), "import", "coco", str(d / "ann.json"), "--images", str(d / "img")]) == 1
    assert "30x10" in capsys.readouterr().err
    assert _counts(db) == (0, 0, 8)
    media = tmp_path / "h_media"
    assert not media.exists() or not [p for p in media.rglob("*") if p.is_file()]


def test_bad_map_option(tmp_path: Path, capsys) -> None:
    d = _coco(tmp_path, [])
    assert main(["--db", str(tmp_path / "h.db"), "import", "coco", str(d / "ann.json"),
                 "--images", str(d / "img"), "--map", "nothing"]) == 1
    assert "expected OLD=NEW" in capsys.readouterr().err


@needs_shared
def test_cli_real_fixtures(tmp_path: Path) -> None:
    db = tmp_path / "h.db"
    stairs = REALDATA / "hazards" / "laas_stairs_roboflow_voc" / "test"
    assert main(["--db", str(db), "import", "voc", str(stairs)]) == 1  # 'Stairs' is unknown
    assert main(["--db", str(db), "import", "voc", str(stairs), "--map", "Stairs=staircase"]) == 0
    assert main(["--db", str(db), "import", "yolo", str(A / "yolo_dataset" / "strict"), "--add-classes"]) == 0
    rgbd = REALDATA / "rgbd" / "open3d_testdata"
    assert main(["--db", str(db), "import", "rgbd", str(rgbd),
                 "--intrinsics", str(rgbd / "camera_primesense.json")]) == 0
    s = Store.open(db)
    try:
        info = s.info()
        assert info["boxes_per_class"]["staircase"] == 74
        assert info["images_with_depth"] == 8
    finally:
        s.close()


def test_class_names_match_ignoring_case_and_separators(tmp_path: Path, capsys) -> None:
    db = tmp_path / "h.db"
    d = _coco(tmp_path, [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 5, 5]},
                         {"id": 2, "image_id": 2, "category_id": 2, "bbox": [1, 1, 5, 5]}],
              cats=[{"id": 1, "name": "Glass Door"}, {"id": 2, "name": "PERSON"}])
    assert main(["--db", str(db), "import", "coco", str(d / "ann.json"), "--images", str(d / "img")]) == 0
    assert "Glass Door -> glass_door" in capsys.readouterr().out
    s = Store.open(db)
    try:
        per = s.info()["boxes_per_class"]
        assert per["glass_door"] == 1 and per["person"] == 1 and _counts(db)[2] == 8
    finally:
        s.close()
