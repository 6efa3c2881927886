"""The camera mount measured from a depth frame's floor (`inference.floor_fit`, `hazardnav mount`):
exact on ray-cast scenes at mounts the fit does not know, the floor (not a desk top) chosen,
refusals by reason; on Open3D's rendered sequence the pitch and the height changes equal the
recorded trajectory's; on a real TUM frame the fitted mount reads two chairs at their own
surface; and the options that carry a mount reach the stored images."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.cli.main import main
from inference.camera import CameraMount, Intrinsics, backproject, pixel_rays
from inference.depth import read_depth_png
from inference.distance import DistanceSettings, estimate_distances
from inference.floor_fit import FloorFitError, fit_floor
from inference.intrinsics_io import load_intrinsics_json
from tests.conftest import REALDATA, needs_shared
from tests.test_geometry_scene import INTR, Panel, render_depth

O3D = REALDATA / "rgbd/open3d_testdata"


def _noisy(depth: np.ndarray, sigma: float = 0.005, seed: int = 1) -> np.ndarray:
    return depth + np.random.default_rng(seed).normal(0.0, sigma, depth.shape)


@pytest.mark.parametrize("height, pitch_deg", [(0.5, 10.0), (1.2, 30.0), (0.3, 0.0), (0.8, -5.0)])
def test_the_fit_recovers_the_mount_of_a_ray_cast_scene(height: float, pitch_deg: float) -> None:
    # a box 2 m ahead and a wall at 4 m; pitched up 5 deg the wall fills most of the lower half
    mount = CameraMount(height=height, pitch=np.deg2rad(pitch_deg), forward=0.1)
    depth = _noisy(render_depth(INTR, mount, [Panel(2.0, -0.5, 0.5, 0.8), Panel(4.0, -3.0, 3.0, 2.5)]))
    fit = fit_floor(depth, INTR)
    assert fit.mount.height == pytest.approx(height, abs=0.015)
    assert np.degrees(fit.mount.pitch) == pytest.approx(pitch_deg, abs=0.3)
    assert abs(fit.roll_deg) < 0.3 and fit.rms_m < 0.01


def test_the_floor_wins_over_a_larger_desk_top() -> None:
    mount = CameraMount(height=1.2, pitch=np.deg2rad(30.0))
    depth = render_depth(INTR, mount, [])
    v, u = np.mgrid[0:INTR.height, 0:INTR.width].astype(float)
    rb = pixel_rays(INTR, u, v) @ mount.rotation_base_optical().T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (0.75 - mount.height) / rb[..., 2]  # the optical depth where the ray meets z = 0.75 m
    x, y = mount.translation()[0] + t * rb[..., 0], t * rb[..., 1]
    desk = (t > 0) & (x > 0.2) & (x < 1.6) & (np.abs(y) < 0.2)
    depth = _noisy(np.where(desk, t, depth))
    lower = desk[INTR.height // 2:]
    assert lower.mean() > 0.5  # the desk top, not the floor, is the largest plane in view
    fit = fit_floor(depth, INTR)
    assert fit.mount.height == pytest.approx(1.2, abs=0.015)
    assert np.degrees(fit.mount.pitch) == pytest.approx(30.0, abs=0.3)


def test_the_fit_is_deterministic_for_a_seed() -> None:
    depth = _noisy(render_depth(INTR, CameraMount(height=0.5, pitch=0.2), [Panel(2.0, -0.5, 0.5, 0.8)]))
    assert fit_floor(depth, INTR, seed=3) == fit_floor(depth, INTR, seed=3)


def test_frames_without_a_floor_are_refused_with_the_reason() -> None:
    mount = CameraMount(height=0.5, pitch=0.0)
    with pytest.raises(FloorFitError, match="depth returns in the lower half"):
        fit_floor(np.full((INTR.height, INTR.width), np.nan), INTR)
    wall = render_depth(INTR, mount, [Panel(1.0, -5.0, 5.0, 3.0)], floor=False)
    with pytest.raises(FloorFitError, match="floor"):
        fit_floor(wall, INTR)
    with pytest.raises(FloorFitError, match="640x480"):
        fit_floor(np.ones((240, 320)), INTR)


@needs_shared
def test_rendered_sequence_pitch_and_height_changes_equal_the_trajectory() -> None:
    """Open3D's 5-frame rendered living room comes with its camera trajectory (world y up).
    The floor's level in that world is not given, so heights are checked up to one constant."""
    intr = load_intrinsics_json(O3D / "camera_primesense.json")
    rows = [r.split() for r in (O3D / "RGBD/trajectory.log").read_text().splitlines() if r.strip()]
    poses = [np.array(rows[i + 1:i + 5], float) for i in range(0, len(rows), 5)]
    offsets = []
    for k, pose in enumerate(poses):
        fit = fit_floor(read_depth_png(O3D / f"RGBD/depth/{k:05d}.png"), intr)
        up = pose[:3, :3].T @ np.array([0.0, 1.0, 0.0])  # world up in the optical frame
        pitch = np.degrees(np.arctan2(-up[2], -up[1]))
        assert np.degrees(fit.mount.pitch) == pytest.approx(pitch, abs=0.1)
        offsets.append(pose[1, 3] - fit.mount.height)  # the floor's level in the world
    assert np.ptp(offsets) < 0.002
    assert np.ptp([p[1, 3] for p in poses]) > 0.09  # the camera did rise: the check has teeth


@needs_shared
def test_real_tum_frame_reads_two_chairs_at_their_own_surface() -> None:
    """A real Kinect frame (TUM RGB-D): two office chairs stand in front of a desk and its
    partition (about 2.3 m), which shows through the gaps between their parts. With the mount
    fitted from the frame itself, each chair's box reads the chair, within 0.25 m of a patch of
    its own backrest, and the scorer agrees with the rules alone."""
    z = read_depth_png(O3D / "RGBD/other_formats/TUM_depth.png", scale=5000.0)
    intr = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    fit = fit_floor(z, intr)
    assert 1.6 < fit.mount.height < 1.9 and 25.0 < np.degrees(fit.mount.pitch) < 32.0  # a hand-held camera
    boxes = np.array([[372, 230, 530, 438], [0, 262, 240, 478]], float)
    backrest = [(240, 262, 420, 500), (290, 340, 20, 110)]  # rows v0:v1, columns u0:u1
    rules = estimate_distances(boxes, ["furniture"] * 2, z, intr, fit.mount,
                               DistanceSettings(layer_weights=None))
    res = estimate_distances(boxes, ["furniture"] * 2, z, intr, fit.mount)
    for j, (v0, v1, u0, u1) in enumerate(backrest):
        vv, uu = np.mgrid[v0:v1, u0:u1]
        ok = np.isfinite(z[vv, uu])
        pb = fit.mount.optical_to_base(backproject(intr, uu[ok].astype(float), vv[ok].astype(float), z[vv, uu][ok]))
        own = float(np.median(np.hypot(pb[:, 0], pb[:, 1])))
        assert res.method[j] == "depth"
        assert res.distance_m[j] == pytest.approx(own, abs=0.25)
        assert res.distance_m[j] < 2.0  # not the partition behind
        assert res.distance_m[j] == pytest.approx(rules.distance_m[j], abs=0.02)


@needs_shared
def test_mount_command_prints_the_fit_and_the_options(capsys) -> None:
    rc = main(["mount", str(O3D / "RGBD/depth/00002.png"), "--intrinsics", str(O3D / "camera_primesense.json")])
    out = capsys.readouterr()
    assert rc == 0, out.err
    fit = json.loads(out.out.strip().splitlines()[-1])
    assert fit["pitch_deg"] == pytest.approx(2.69, abs=0.1)
    assert f"--camera-height {fit['height_m']:.3f} --camera-pitch {fit['pitch_deg']:.2f}" in out.out
    rc = main(["mount", str(O3D / "RGBD/color/00000.jpg"), "--intrinsics", str(O3D / "camera_primesense.json")])
    err = capsys.readouterr().err
    assert rc == 1 and "00000.jpg" in err and "one channel" in err
