"""RGB-D datasets in their own layouts ([realdata] 3), one intrinsics parser for every form
([realdata] 4) and depth that is silently wrong ([safe] 7): a 7-Scenes / 3DMatch sequence
(frame-N.color|depth|pose, camera-intrinsics.txt, 65535 = no reading) with its poses as the
images' robot poses, a layout named by hand, all-zero and all-NaN depth frames."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.cli.main import main
from inference.intrinsics_io import IntrinsicsError, load_intrinsics
from labeling.errors import ImportFormatError
from labeling.formats import read_dataset
from labeling.formats.rgbd_layouts import map_pose
from labeling.store import Store

K_TEXT = "585 0 320\n0 585 240\n0 0 1\n"  # 7-Scenes' published Kinect intrinsics, as 3DMatch writes them


def _yaw_pose(x: float, y: float, z: float, yaw_deg: float) -> np.ndarray:
    """Camera-to-world in a KinectFusion world (y down): the camera turned `yaw_deg` to the
    left about the world's up axis, at (x, y, z)."""
    a = math.radians(yaw_deg)
    # turning left about up (-y) is a rotation about +y by -a in the y-down optical convention
    r = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, (x, y, z)
    return m


def seven_scenes(root: Path, frames: int = 3, w: int = 16, h: int = 12) -> Path:
    """A 7-Scenes style scene: seq-01/frame-00000N.{color.png,depth.png,pose.txt} and, as
    3DMatch ships it, camera-intrinsics.txt beside the sequence."""
    seq = root / "seq-01"
    seq.mkdir(parents=True)
    for i in range(frames):
        Image.new("RGB", (w, h), (10 * i, 50, 90)).save(seq / f"frame-{i:06d}.color.png")
        d = np.full((h, w), 1000 + 100 * i, np.uint16)
        d[0, :] = 65535  # 7-Scenes' "no reading"
        d[1, :3] = 0
        Image.fromarray(d).save(seq / f"frame-{i:06d}.depth.png")
        m = _yaw_pose(0.5 * i, -0.1, 2.0, 30.0 * i)
        (seq / f"frame-{i:06d}.pose.txt").write_text(
            "\n".join("\t".join(f"{v:.8e}" for v in row) for row in m) + "\n")
    (root / "camera-intrinsics.txt").write_text(K_TEXT)
    return root


def _depth(rec) -> np.ndarray:
    data = rec.depth_data if rec.depth_data is not None else rec.depth_file.read_bytes()
    return np.array(Image.open(io.BytesIO(data)))


def test_seven_scenes_sequence_with_poses_and_intrinsics(tmp_path: Path) -> None:
    r = read_dataset("rgbd", seven_scenes(tmp_path / "chess"))
    assert [im.name for im in r.images] == [f"seq-01/frame-{i:06d}.color.png" for i in range(3)]
    for i, im in enumerate(r.images):
        d = _depth(im)
        assert int(d[0, 0]) == 0 and int(d[1, 0]) == 0  # 65535 and 0: no reading
        assert int(d[5, 5]) == 1000 + 100 * i and im.depth_scale == 1000.0
        assert (im.intrinsics["fx"], im.intrinsics["cx"], im.intrinsics["cy"]) == (585, 320, 240)
        assert (im.intrinsics["width"], im.intrinsics["height"]) == (16, 12)
        # map frame: x = the world's z (ahead of the first camera), y = -x, yaw = the turn left
        x, y, yaw = im.pose
        assert x == pytest.approx(2.0) and y == pytest.approx(-0.5 * i)
        assert math.degrees(yaw) == pytest.approx(30.0 * i)
        assert im.meta["world_up"] == "-y" and np.allclose(im.meta["camera_to_world"],
                                                           _yaw_pose(0.5 * i, -0.1, 2.0, 30.0 * i))
    assert not r.warnings


def test_seven_scenes_import_cli_stores_the_poses(tmp_path: Path, capsys) -> None:
    root = seven_scenes(tmp_path / "office")
    db = tmp_path / "h.db"
    rc = main(["--db", str(db), "import", "rgbd", str(root)])
    assert rc == 0, capsys.readouterr().err
    with Store.open(db) as s:
        imgs = [s.images.get(i["id"]) for i in s.images.find()]
    assert len(imgs) == 3
    assert sorted(round(math.degrees(im["pose"][2])) for im in imgs) == [0, 30, 60]


def test_world_up_z_for_a_motion_capture_world() -> None:
    m = np.eye(4)
    m[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # a level camera looking along world +x
    m[:3, 3] = (1.0, 2.0, 1.3)
    assert map_pose(m.tolist(), "z") == pytest.approx((1.0, 2.0, 0.0))


def test_a_layout_named_by_hand(tmp_path: Path, capsys) -> None:
    root = tmp_path / "odd"
    for i in range(2):
        (root / "cam0").mkdir(parents=True, exist_ok=True)
        (root / "range").mkdir(exist_ok=True)
        (root / "traj").mkdir(exist_ok=True)
        Image.new("RGB", (8, 6), (i, 0, 0)).save(root / "cam0" / f"shot_{i}.jpg")
        Image.fromarray(np.full((6, 8), 700 + i, np.uint16)).save(root / "range" / f"{i}_d.png")
        (root / "traj" / f"{i}.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (root / "k.txt").write_text("10 0 4\n0 10 3\n0 0 1\n")
    parts = {"color": "cam0/shot_{id}.jpg", "depth": "range/{id}_d.png", "pose": "traj/{id}.txt"}
    r = read_dataset("rgbd", root, parts=parts, intrinsics=root / "k.txt")
    assert [int(_depth(im)[0, 0]) for im in r.images] == [700, 701]
    assert all(im.pose == pytest.approx((0.0, 0.0, 0.0)) for im in r.images)
    with pytest.raises(ImportFormatError, match=r"no depth file range/1_d\.png for it"):
        (root / "range" / "1_d.png").unlink()
        read_dataset("rgbd", root, parts=parts)
    db = tmp_path / "h.db"
    rc = main(["--db", str(db), "import", "rgbd", str(root), "--color-files", "cam0/shot_{id}.jpg",
               "--depth-files", "range/{id}.png"])
    assert rc == 1 and "no depth file range/0.png" in capsys.readouterr().err


def test_all_zero_and_all_nan_depth_keep_no_depth_with_a_warning(tmp_path: Path, capsys) -> None:
    root = tmp_path / "d"
    for name, c in (("good", 1), ("zero", 2), ("nan", 3), ("none", 4)):
        Image.new("RGB", (8, 6), (c, 0, 0)).save(root / "color" / f"{name}.png") if (root / "color").exists() \
            else ((root / "color").mkdir(parents=True), (root / "depth").mkdir(),
                  Image.new("RGB", (8, 6), (c, 0, 0)).save(root / "color" / f"{name}.png"))
    Image.fromarray(np.full((6, 8), 1500, np.uint16)).save(root / "depth" / "good.png")
    Image.fromarray(np.zeros((6, 8), np.uint16)).save(root / "depth" / "zero.png")
    Image.fromarray(np.full((6, 8), np.nan, np.float32), mode="F").save(root / "depth" / "nan.tif")
    Image.fromarray(np.full((6, 8), 65535, np.uint16)).save(root / "depth" / "none.png")
    r = read_dataset("rgbd", root)
    has = {Path(im.name).stem: (im.depth_data is not None or im.depth_file is not None) for im in r.images}
    assert has == {"good": True, "zero": False, "nan": False, "none": False}
    assert len(r.warnings) == 3 and all("depth has no valid pixel" in w for w in r.warnings)
    db = tmp_path / "h.db"
    assert main(["--db", str(db), "import", "rgbd", str(root)]) == 0
    err = capsys.readouterr().err
    assert err.count("warning:") == 3 and "zero.png: depth has no valid pixel" in err
    with Store.open(db) as s:
        depths = sorted(s.images.load_depth(i["id"]) is not None for i in s.images.find())
    assert depths == [False, False, False, True]


# ------------------------------------------------------------------ 4. one intrinsics parser


FORMS = {
    "fx.json": json.dumps({"fx": 585.0, "fy": 586.0, "cx": 320.0, "cy": 240.0}),
    "fx_size.json": json.dumps({"fx": 585.0, "fy": 586.0, "cx": 320.0, "cy": 240.0, "width": 640,
                                "height": 480, "dist": [0.1, 0, 0, 0, 0]}),
    "k.json": json.dumps({"K": [[585.0, 0, 320.0], [0, 586.0, 240.0], [0, 0, 1]]}),
    "realsense.json": json.dumps({"color": {"width": 640, "height": 480, "fx": 585.0, "fy": 586.0,
                                            "ppx": 320.0, "ppy": 240.0, "coeffs": [0, 0, 0, 0, 0]}}),
    "open3d.json": json.dumps({"width": 640, "height": 480,
                               "intrinsic_matrix": [585.0, 0, 0, 0, 586.0, 0, 320.0, 240.0, 1]}),
    # camera_calibration's ost.yaml, as `ros2 run camera_calibration cameracalibrator` saves it
    "ost.yaml": ("image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\ncamera_matrix:\n"
                 "  rows: 3\n  cols: 3\n  data: [585.0, 0.0, 320.0, 0.0, 586.0, 240.0, 0.0, 0.0, 1.0]\n"
                 "distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n"
                 "  data: [0.1, 0.0, 0.0, 0.0, 0.0]\nrectification_matrix:\n  rows: 3\n  cols: 3\n"
                 "  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n"),
    # `ros2 topic echo --once /camera/color/camera_info > info.yaml`
    "echo.yaml": ("header:\n  stamp:\n    sec: 1700000000\n    nanosec: 5\n  frame_id: camera_color_optical_frame\n"
                  "height: 480\nwidth: 640\ndistortion_model: plumb_bob\nd:\n- 0.1\n- 0.0\n- 0.0\n- 0.0\n- 0.0\n"
                  "k:\n- 585.0\n- 0.0\n- 320.0\n- 0.0\n- 586.0\n- 240.0\n- 0.0\n- 0.0\n- 1.0\n"
                  "r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n"
                  "p: [585.0, 0.0, 320.0, 0.0, 0.0, 586.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]\n"
                  "binning_x: 0\nbinning_y: 0\nroi:\n  x_offset: 0\n  y_offset: 0\n  height: 0\n  width: 0\n"
                  "  do_rectify: false\n---\n"),
    "camera-intrinsics.txt": "5.85e+02 0 3.2e+02\n0 586 240\n0 0 1\n",
}


@pytest.mark.parametrize("name", sorted(FORMS))
def test_every_intrinsics_form_gives_the_same_camera(tmp_path: Path, name: str) -> None:
    p = tmp_path / name
    p.write_text(FORMS[name])
    i = load_intrinsics(p, 640, 480)
    assert (i.fx, i.fy, i.cx, i.cy, i.width, i.height) == (585.0, 586.0, 320.0, 240.0, 640, 480)
    if name in ("fx_size.json", "ost.yaml", "echo.yaml"):
        assert i.distortion[0] == 0.1
    with pytest.raises(IntrinsicsError, match="intrinsics are for 640x480 but the image is 320x240"
                       if name in ("fx_size.json", "realsense.json", "open3d.json", "ost.yaml", "echo.yaml")
                       else "no such"):
        load_intrinsics(p, 320, 240) if "size" in name or name in ("realsense.json", "open3d.json", "ost.yaml",
                                                                     "echo.yaml") else load_intrinsics(tmp_path / "no such")


def test_intrinsics_errors_name_the_file_and_field(tmp_path: Path) -> None:
    p = tmp_path / "k.txt"
    p.write_text("585 0 320\n0 586 240\n")
    with pytest.raises(IntrinsicsError, match=r"k\.txt: a camera matrix as text needs 9 numbers"):
        load_intrinsics(p, 640, 480)
    p.write_text(json.dumps({"fx": 5, "fy": 5, "cx": 3}))
    with pytest.raises(IntrinsicsError, match=r"k\.txt: field 'cy': missing"):
        load_intrinsics(p, 640, 480)
    p.write_text(json.dumps({"fx": 5, "fy": 5, "cx": 3, "cy": 2}))
    with pytest.raises(IntrinsicsError, match="gives no image size"):
        load_intrinsics(p)


@pytest.mark.parametrize("name", ["fx.json", "ost.yaml", "camera-intrinsics.txt"])
def test_import_rgbd_and_mount_take_the_same_files(tmp_path: Path, name: str, capsys) -> None:
    """`mount` used to refuse the fx/fy/cx/cy JSON `import rgbd` took (field 'width' missing)."""
    from inference.camera import CameraMount
    from tests.test_geometry_scene import INTR, render_depth

    f = tmp_path / name
    f.write_text(FORMS[name].replace("585.0", str(INTR.fx)).replace("586.0", str(INTR.fy))
                 .replace("5.85e+02", str(INTR.fx)).replace("586", str(INTR.fy))
                 .replace("320.0", str(INTR.cx)).replace("3.2e+02", str(INTR.cx)).replace("240.0", str(INTR.cy))
                 .replace(" 240\n", f" {INTR.cy}\n"))
    depth = render_depth(INTR, CameraMount(height=0.9, pitch=math.radians(20)), [])
    png = tmp_path / "d.png"
    Image.fromarray(np.nan_to_num(depth * 1000).astype(np.uint16)).save(png)
    assert main(["mount", str(png), "--intrinsics", str(f), "--json"]) == 0, capsys.readouterr().err
    fit = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert fit["height_m"] == pytest.approx(0.9, abs=0.01)
    root = tmp_path / "frames"
    (root / "color").mkdir(parents=True)
    (root / "depth").mkdir()
    Image.new("RGB", (INTR.width, INTR.height)).save(root / "color" / "a.png")
    Image.open(png).save(root / "depth" / "a.png")
    assert main(["--db", str(tmp_path / "h.db"), "import", "rgbd", str(root), "--intrinsics", str(f)]) == 0


def test_a_depth_frame_linked_from_outside_is_refused(tmp_path: Path) -> None:
    root = seven_scenes(tmp_path / "scene", frames=1)
    outside = tmp_path / "other" / "d.png"
    outside.parent.mkdir()
    d = np.full((12, 16), 800, np.uint16)
    d[0, 0] = 65535  # re-encoded on the way in: the link is checked all the same
    Image.fromarray(d).save(outside)
    target = root / "seq-01" / "frame-000000.depth.png"
    target.unlink()
    target.symlink_to(outside)
    with pytest.raises(ImportFormatError, match="frame-000000.depth.png: reached through the symbolic link"):
        read_dataset("rgbd", root)
    assert read_dataset("rgbd", root, follow_symlinks=True).images
