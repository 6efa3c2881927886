"""RGB-D import: layouts (color/+depth/, TUM lists, flat pairs), timestamp association, depth
encodings (16-bit mm, TUM 5000, float metres, 8-bit refused) and intrinsics files."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from labeling.errors import ImportFormatError
from labeling.formats import read_dataset
from labeling.formats.rgbd import associate, read_intrinsics


def _rgb(p: Path, c: int = 0, w: int = 8, h: int = 6) -> None:
    p.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (w, h), (c, 0, 0)).save(p)


def _depth(p: Path, value, dtype=np.uint16, w: int = 8, h: int = 6) -> None:
    p.parent.mkdir(parents=True, exist_ok=True)
    a = np.full((h, w), value, dtype)
    if dtype == np.float32:
        Image.fromarray(a, mode="F").save(p.with_suffix(".tif"))
    else:
        Image.fromarray(a).save(p)


def _depth_values(rec) -> np.ndarray:
    data = rec.depth_data if rec.depth_data is not None else rec.depth_file.read_bytes()
    return np.array(Image.open(io.BytesIO(data)))


def test_color_depth_folders_by_stem(tmp_path: Path) -> None:
    for i in range(3):
        _rgb(tmp_path / "color" / f"f{i}.png", i)
        _depth(tmp_path / "depth" / f"f{i}.png", 1000 + i)
    r = read_dataset("rgbd", tmp_path)
    assert [im.name for im in r.images] == ["color/f0.png", "color/f1.png", "color/f2.png"]
    assert [int(_depth_values(im)[0, 0]) for im in r.images] == [1000, 1001, 1002]
    assert all(im.depth_scale == 1000.0 for im in r.images)


def test_color_depth_folders_sorted_order_when_names_differ(tmp_path: Path) -> None:
    for i in range(2):
        _rgb(tmp_path / "color" / f"rgb_{i:03d}.jpg", i)
        _depth(tmp_path / "depth" / f"depth_{i:03d}.png", 500 + i)
    r = read_dataset("rgbd", tmp_path, depth_scale=4000)
    assert [int(_depth_values(im)[0, 0]) for im in r.images] == [500, 501]
    assert r.images[0].depth_scale == 4000


def test_unmatched_colour_frame_is_named(tmp_path: Path) -> None:
    _rgb(tmp_path / "color" / "a.png")
    _rgb(tmp_path / "color" / "b.png")
    _depth(tmp_path / "depth" / "a.png", 10)
    with pytest.raises(ImportFormatError, match=r"b\.png: no depth file with the same name"):
        read_dataset("rgbd", tmp_path)


def test_tum_lists_nearest_timestamp(tmp_path: Path) -> None:
    for i, t in enumerate(["1.000", "1.033", "1.066"]):
        _rgb(tmp_path / "rgb" / f"{t}.png", i)
    for t, v in [("1.005", 5000), ("1.040", 10000), ("1.200", 1)]:
        _depth(tmp_path / "depth" / f"{t}.png", v)
    (tmp_path / "rgb.txt").write_text("# color images\n# file\n# timestamp filename\n"
                                      "1.000 rgb/1.000.png\n1.033 rgb/1.033.png\n1.066 rgb/1.066.png\n")
    (tmp_path / "depth.txt").write_text("1.005 depth/1.005.png\n1.040 depth/1.040.png\n1.200 depth/1.200.png\n")
    r = read_dataset("rgbd", tmp_path)
    # 1.066 has no depth within 0.02 s; 1.040 goes to 1.033 (7 ms), not 1.066 (26 ms)
    assert [(im.name, im.capture_time) for im in r.images] == [("rgb/1.000.png", 1.0), ("rgb/1.033.png", 1.033)]
    assert [im.depth_scale for im in r.images] == [5000.0, 5000.0]  # TUM auto-detected
    assert int(_depth_values(r.images[1])[0, 0]) == 10000


def test_associate_uses_each_depth_once() -> None:
    pairs = associate([(1.0, "a"), (1.01, "b")], [(1.005, "d")], 0.02)
    assert pairs == [(1.0, "a", "d")] or pairs == [(1.01, "b", "d")]
    assert len(pairs) == 1


def test_eight_bit_depth_is_refused(tmp_path: Path) -> None:
    _rgb(tmp_path / "color" / "a.png")
    _depth(tmp_path / "depth" / "a.png", 7, np.uint8)
    with pytest.raises(ImportFormatError, match=r"depth/a\.png: 8-bit depth image \(mode L\)"):
        read_dataset("rgbd", tmp_path)


def test_float_metres_become_millimetres(tmp_path: Path) -> None:
    _rgb(tmp_path / "color" / "a.png")
    _depth(tmp_path / "depth" / "a.tif", 1.25, np.float32)
    r = read_dataset("rgbd", tmp_path)
    assert r.images[0].depth_scale == 1000.0
    assert int(_depth_values(r.images[0])[0, 0]) == 1250


def test_depth_size_must_match(tmp_path: Path) -> None:
    _rgb(tmp_path / "color" / "a.png")
    _depth(tmp_path / "depth" / "a.png", 7, w=4)
    with pytest.raises(ImportFormatError, match="depth is 4x6 but its colour image a.png is 8x6"):
        read_dataset("rgbd", tmp_path)


@pytest.mark.parametrize("doc,want", [
    ({"width": 8, "height": 6, "intrinsic_matrix": [500, 0, 0, 0, 501, 0, 3.5, 2.5, 1]}, (500, 501, 3.5, 2.5)),
    ({"fx": 1, "fy": 2, "cx": 3, "cy": 4}, (1, 2, 3, 4)),
    ({"fx": 1, "fy": 2, "ppx": 3, "ppy": 4, "coeffs": [0.1, 0, 0, 0, 0], "model": "brown"}, (1, 2, 3, 4)),
    ({"K": [[7, 0, 1], [0, 8, 2], [0, 0, 1]]}, (7, 8, 1, 2)),
    ({"intrinsic": {"width": 8, "height": 6, "intrinsic_matrix": [9, 0, 0, 0, 9, 0, 4, 3, 1]},
      "extrinsic": [1] * 16}, (9, 9, 4, 3)),
])
def test_intrinsics_files(tmp_path: Path, doc: dict, want: tuple) -> None:
    (tmp_path / "i.json").write_text(json.dumps(doc))
    k = read_intrinsics(tmp_path / "i.json")
    assert (k["fx"], k["fy"], k["cx"], k["cy"]) == want


def test_intrinsics_for_another_size_are_refused(tmp_path: Path) -> None:
    _rgb(tmp_path / "d" / "color" / "a.png")
    _depth(tmp_path / "d" / "depth" / "a.png", 7)
    (tmp_path / "i.json").write_text(json.dumps({"width": 640, "height": 480, "intrinsic_matrix":
                                                 [1, 0, 0, 0, 1, 0, 1, 1, 1]}))
    with pytest.raises(ImportFormatError, match="intrinsics are for 640x480 but the image is 8x6"):
        read_dataset("rgbd", tmp_path / "d", intrinsics=tmp_path / "i.json")


def test_rgbd_into_store_keeps_depth_and_intrinsics(tmp_path: Path, store) -> None:
    _rgb(tmp_path / "color" / "a.png", 3)
    _depth(tmp_path / "depth" / "a.png", 1234)
    (tmp_path / "i.json").write_text(json.dumps({"fx": 5, "fy": 6, "cx": 4, "cy": 3}))
    s = store.import_records(read_dataset("rgbd", tmp_path, intrinsics=tmp_path / "i.json"))
    assert s["images"] == 1
    iid = store.images.find()[0]["id"]
    assert int(store.images.load_depth(iid)[0, 0]) == 1234
    assert store.images.get(iid)["intrinsics"]["fx"] == 5


def test_intrinsics_file_in_the_folder_is_used(tmp_path: Path) -> None:
    _rgb(tmp_path / "color" / "a.png")
    _depth(tmp_path / "depth" / "a.png", 7)
    (tmp_path / "camera_intrinsic.json").write_text(json.dumps(
        {"width": 8, "height": 6, "intrinsic_matrix": [4, 0, 0, 0, 4, 0, 3.5, 2.5, 1]}))
    r = read_dataset("rgbd", tmp_path)
    assert r.images[0].intrinsics["fx"] == 4 and r.images[0].intrinsics["cy"] == 2.5


def test_import_rgbd_stores_the_camera_mount_the_distance_job_reads(tmp_path: Path, capsys) -> None:
    """`import rgbd --camera-height/--camera-pitch` stores the mount with every frame, as bag
    import does (the distance job's floor-plane distances depend on it); a bad value is a
    usage error naming the option, and nothing is imported."""
    from app.cli.main import main
    from app.jobs.kinds.perception import camera_mount_for
    from inference.camera import CameraMount
    from labeling.store import Store

    for i in range(2):
        _rgb(tmp_path / "d" / "color" / f"f{i}.png", i)
        _depth(tmp_path / "d" / "depth" / f"f{i}.png", 900 + i)
    db = tmp_path / "s.db"
    assert main(["--db", str(db), "import", "rgbd", str(tmp_path / "d"), "--camera-height", "1.25",
                 "--camera-pitch", "12.5"]) == 0
    store = Store.open(db, create=False)
    try:
        imgs = store.images.find()
        assert len(imgs) == 2
        for img in imgs:
            m = camera_mount_for(store.images.get(img["id"]))
            assert m.height == pytest.approx(1.25) and np.degrees(m.pitch) == pytest.approx(12.5)
            assert m.forward == 0.0
    finally:
        store.close()
    db2 = tmp_path / "s2.db"
    assert main(["--db", str(db2), "import", "rgbd", str(tmp_path / "d")]) == 0
    store = Store.open(db2, create=False)
    try:  # without options: no stored mount, the default applies
        img = store.images.get(store.images.find()[0]["id"])
        assert "camera_mount" not in (img.get("meta") or {}) and camera_mount_for(img) == CameraMount()
    finally:
        store.close()
    db3 = tmp_path / "s3.db"
    rc = main(["--db", str(db3), "import", "rgbd", str(tmp_path / "d"), "--camera-pitch", "95"])
    assert rc == 2 and "--camera-pitch" in capsys.readouterr().err
    if db3.exists():
        store = Store.open(db3, create=False)
        try:
            assert store.images.find() == []
        finally:
            store.close()


def test_a_record_meta_that_is_not_json_names_its_image_and_stores_nothing(tmp_path: Path, store) -> None:
    from labeling.errors import ValidationError

    _rgb(tmp_path / "color" / "a.png")
    _rgb(tmp_path / "color" / "b.png", 5)
    _depth(tmp_path / "depth" / "a.png", 7)
    _depth(tmp_path / "depth" / "b.png", 8)
    recs = read_dataset("rgbd", tmp_path)
    recs.images[0].meta = {"camera_mount": {"height": 0.8, "pitch": 0.1, "forward": 0.0}}
    recs.images[1].meta = {"camera_mount": {"height": float("nan")}}
    with pytest.raises(ValidationError, match=r"b\.png.*meta is not JSON"):
        store.import_records(recs)
    assert store.images.find() == []
    recs.images[1].meta = None
    store.import_records(recs)
    by_name = {i["name"]: store.images.get(i["id"]) for i in store.images.find()}
    assert len(by_name) == 2, by_name.keys()
    a, b = (by_name[k] for k in sorted(by_name))
    assert a["meta"]["camera_mount"]["height"] == 0.8 and not b["meta"]
