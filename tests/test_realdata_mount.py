"""`mount` must not mistake a table for the floor ([realdata] 5): in a ray-cast kitchen (camera
1.3 m up, a 0.75 m table top filling most of the view) a single frame says how sure it is,
`--strict` fails on doubt, a sequence takes the consensus (the lowest plane a quarter of the
frames agree on), and a 7-Scenes sequence with poses puts every plane into the world, so a
moving camera's table frames are outvoted and each frame's height comes from its pose."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.cli.main import main
from inference.camera import CameraMount, Intrinsics, pixel_rays
from inference.floor_fit import fit_floor
from inference.mount_check import FrameInput, assess, consensus, map_axes_pose
from tests.test_geometry_scene import Panel, render_depth

INTR = Intrinsics.d435i(320, 240)
TABLE_TOP = 0.75


def kitchen(mount: CameraMount, table_from: float, seed: int = 1) -> np.ndarray:
    """Depth (m) of a kitchen: a wall 3.5 m ahead and a table top at 0.75 m from `table_from`
    metres ahead of the camera to 3 m, 4 m wide; the floor shows only in front of the table."""
    depth = render_depth(INTR, mount, [Panel(3.5, -3.0, 3.0, 2.5)])
    v, u = np.mgrid[0:INTR.height, 0:INTR.width].astype(float)
    rb = pixel_rays(INTR, u, v) @ mount.rotation_base_optical().T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (TABLE_TOP - mount.height) / rb[..., 2]
    x, y = mount.translation()[0] + t * rb[..., 0], t * rb[..., 1]
    top = (t > 0) & (x > table_from) & (x < 3.0) & (np.abs(y) < 2.0) & (t < np.nan_to_num(depth, nan=np.inf))
    d = np.where(top, t, depth)
    return (d + np.random.default_rng(seed).normal(0.0, 0.004, d.shape)).astype(np.float32)


def _png(path: Path, depth_m: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.nan_to_num(np.round(depth_m * 1000), nan=0).clip(0, 65534).astype(np.uint16)).save(path)
    return path


def _intr_file(path: Path) -> Path:
    path.write_text(json.dumps({"fx": INTR.fx, "fy": INTR.fy, "cx": INTR.cx, "cy": INTR.cy}))
    return path


MOUNT = CameraMount(height=1.3, pitch=math.radians(25.0))


def test_a_table_filling_the_view_is_flagged_not_trusted() -> None:
    fit = fit_floor(kitchen(CameraMount(1.3, math.radians(30.0)), 0.3), INTR)
    assert fit.mount.height == pytest.approx(1.3 - TABLE_TOP, abs=0.02)  # one frame cannot know
    assert any("patch is small" in w for w in assess(fit))


def test_a_thin_strip_of_floor_past_the_table_is_taken_and_flagged() -> None:
    fit = fit_floor(kitchen(MOUNT, 0.55), INTR)  # ~7% of the returns are floor, under the table's
    assert fit.mount.height == pytest.approx(1.3, abs=0.1)  # the lower plane wins, not the table
    warnings = assess(fit)
    assert any("holds only" in w for w in warnings) and any("patch is small" in w for w in warnings)


def test_a_clear_floor_has_no_warning() -> None:
    fit = fit_floor(kitchen(MOUNT, 1.5), INTR)
    assert fit.mount.height == pytest.approx(1.3, abs=0.01)
    assert assess(fit) == []
    assert fit.share > 0.5 and min(fit.extent_m) > 0.5 and fit.below_share == 0.0


def test_mount_strict_exits_non_zero_on_doubt(tmp_path: Path, capsys) -> None:
    k = _intr_file(tmp_path / "k.json")
    d = _png(tmp_path / "table.png", kitchen(CameraMount(1.3, math.radians(30.0)), 0.3))
    assert main(["mount", str(d), "--intrinsics", str(k)]) == 0
    cap = capsys.readouterr()
    assert "warning: the plane's patch is small" in cap.err
    out = json.loads(cap.out.strip().splitlines()[-1])
    assert out["warnings"] and out["inlier_share"] > 0.9 and out["extent_m"][1] < 0.5
    assert main(["mount", str(d), "--intrinsics", str(k), "--strict"]) == 1
    assert "warning(s) (--strict)" in capsys.readouterr().err
    clear = _png(tmp_path / "clear.png", kitchen(MOUNT, 1.5))
    assert main(["mount", str(clear), "--intrinsics", str(k), "--strict"]) == 0
    assert "confidence: no warnings" in capsys.readouterr().out


def test_a_fixed_camera_sequence_takes_the_floor_the_frames_agree_on(tmp_path: Path, capsys) -> None:
    """A robot (camera fixed at 1.3 m, 25 deg) drives up to a table: early frames see floor
    past it, the last ones only the table top. Each table frame alone says 0.55 m."""
    k = _intr_file(tmp_path / "k.json")
    starts = [1.6, 1.3, 1.0, 0.45, 0.35, 0.3]
    files = [str(_png(tmp_path / f"f{i}.png", kitchen(MOUNT, s, seed=i))) for i, s in enumerate(starts)]
    assert main(["mount", *files, "--intrinsics", str(k), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["height_m"] == pytest.approx(1.3, abs=0.01) and out["pitch_deg"] == pytest.approx(25.0, abs=0.3)
    assert [f["agrees"] for f in out["frames"]] == [True, True, True, False, False, False]
    assert any("3 of 6 frames disagree" in w and "above the floor" in w for w in out["warnings"])
    assert main(["mount", *files, "--intrinsics", str(k), "--strict"]) == 1


def _seven_scenes_kitchen(root: Path, frames: list[tuple[float, float, float, float]], level: float) -> Path:
    """A 7-Scenes folder: per frame (map x, height, pitch deg, table start); the world is
    KinectFusion's (y down), its origin `level` metres above the floor... i.e. floor at map z = level."""
    seq = root / "seq-01"
    r_mw = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # map axes from world axes (-y up)
    for i, (x, h, pitch, table_from) in enumerate(frames):
        m = CameraMount(h, math.radians(pitch))
        _png(seq / f"frame-{i:06d}.depth.png", kitchen(m, table_from, seed=i))
        Image.new("RGB", (INTR.width, INTR.height), (i, 0, 0)).save(seq / f"frame-{i:06d}.color.png")
        pose = np.eye(4)
        pose[:3, :3] = r_mw.T @ m.rotation_base_optical()
        pose[:3, 3] = r_mw.T @ np.array([x, 0.0, h + level])
        (seq / f"frame-{i:06d}.pose.txt").write_text("\n".join(" ".join(f"{v:.9f}" for v in row) for row in pose))
    (root / "camera-intrinsics.txt").write_text(f"{INTR.fx} 0 {INTR.cx}\n0 {INTR.fy} {INTR.cy}\n0 0 1\n")
    return root


HAND_HELD = [(0.0, 1.32, 22.0, 1.6), (0.2, 1.28, 27.0, 1.2), (0.4, 1.35, 24.0, 0.45), (0.5, 1.25, 30.0, 0.35),
             (0.6, 1.30, 26.0, 0.30)]


def test_poses_put_every_plane_into_the_world(tmp_path: Path, capsys) -> None:
    root = _seven_scenes_kitchen(tmp_path / "kitchen", HAND_HELD, level=-0.4)
    assert main(["mount", str(root), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["floor_level_m"] == pytest.approx(-0.4, abs=0.02)
    assert out["source"].startswith("the poses and the floor level 2 of 5 frames agree on")
    heights = [f["height_m"] for f in out["frames"]]
    assert heights == pytest.approx([h for _x, h, _p, _t in HAND_HELD], abs=0.02)
    assert out["height_m"] == pytest.approx(1.30, abs=0.02)
    assert [f["pitch_deg"] for f in out["frames"]] == pytest.approx([p for _x, _h, p, _t in HAND_HELD], abs=1e-3)
    assert [f["agrees"] for f in out["frames"]] == [True, True, False, False, False]
    assert any("3 of 5 frames disagree" in w for w in out["warnings"])


def test_a_known_world_floor_gives_the_height_from_the_poses(tmp_path: Path, capsys) -> None:
    root = _seven_scenes_kitchen(tmp_path / "kitchen", HAND_HELD[2:], level=0.25)  # table frames only
    assert main(["mount", str(root), "--json"]) == 0  # the depth alone: the table, 0.75 m too high
    wrong = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert wrong["height_m"] == pytest.approx(1.3 - TABLE_TOP, abs=0.05)
    assert main(["mount", str(root), "--floor-level", "0.25", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["height_m"] == pytest.approx(1.30, abs=1e-3) and out["floor_level_m"] == 0.25
    assert [f["agrees"] for f in out["frames"]] == [False, False, False]  # the fits are the tables


def test_consensus_with_frames_that_found_no_floor() -> None:
    fits = [FrameInput("a", fit_floor(kitchen(MOUNT, 1.5), INTR)), FrameInput("b", error="no floor-like plane")]
    est = consensus(fits)
    assert est.mount.height == pytest.approx(1.3, abs=0.01)
    assert any("1 of 2 frames found no floor (b: no floor-like plane)" in w for w in est.warnings)
    with pytest.raises(ValueError, match="no frame found a floor"):
        consensus([FrameInput("b", error="no floor-like plane")])
    pose = map_axes_pose(np.eye(4), "z")
    assert np.allclose(pose, np.eye(4))
