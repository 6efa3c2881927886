"""The live frame pipeline on the simulated robot: frames flow through detection (ground truth
until a model is active, and labelled so), distance, tracking, planning and zones, and the
robot moves along a planned, zone-coloured path. Plus the pure drawing helpers' geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.pipeline import GROUND_TRUTH, FramePipeline
from app.ui import scene as sn
from app.ui.render import box_segments, depth_colormap, path_segments, zone_colours
from tests.conftest import REALDATA, needs_shared


def test_sim_robot_drives_a_coloured_path():
    from app.live.sim_drive import SimDrive

    drive = SimDrive(seed=0, fps=10.0, camera=True)
    start = np.array(drive.pose[:2])
    results = [drive.step() for _ in range(12)]
    last = results[-1]
    assert not last.errors, last.errors
    assert last.detection_source == GROUND_TRUTH
    assert len(last.path) >= 2 and len(last.segments) == len(last.path) - 1
    assert set(np.unique(last.segment_zones)) <= {0, 1, 2}
    assert last.zone in ("green", "yellow", "red")
    assert len(last.hazards) >= len(drive.world.hazards)
    assert last.frame.rgb is not None and last.frame.rgb.shape == (480, 640, 3)
    seen = [d for r in results for d in r.detections]
    assert all(d["box"] is not None for d in seen)
    moved = np.hypot(*(np.array(drive.pose[:2]) - start))
    assert moved > 0.05, "the planner never moved the robot"


def test_a_failing_stage_is_recorded_and_the_rest_still_run():
    ran = []

    def broken(_res):
        raise ValueError("no depth")

    pipe = FramePipeline([("a", broken), ("b", lambda r: ran.append("b"))])
    from app.pipeline import Frame

    res = pipe(Frame(t=0.0, pose=(0.0, 0.0, 0.0)))
    assert res.errors == {"a": "ValueError: no depth"} and ran == ["b"]
    assert set(res.timings_ms) == {"a", "b"}


def test_box_segments_land_on_the_pixels():
    segs, cols = box_segments(sn.ANNOTATE_ORIGIN, 640, 480, [[10, 20, 110, 220]], [(1, 2, 3)])
    assert segs.shape == (4, 2, 3) and (cols == [1, 2, 3]).all()
    corners = {sn.world_to_pixel(sn.ANNOTATE_ORIGIN, 640, 480, p) for p in segs[:, 0]}
    assert {(round(u), round(v)) for u, v in corners} == {(10, 20), (110, 20), (110, 220),
                                                          (10, 220)}


def test_click_ray_maps_back_to_the_pixel():
    target = sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, 123.0, 456.0)
    pos, _, _ = sn.plane_camera(sn.ANNOTATE_ORIGIN, 640, 480)
    d = target - pos
    u, v = sn.ray_to_pixel(sn.ANNOTATE_ORIGIN, 640, 480, pos, d / np.linalg.norm(d))
    assert abs(u - 123.0) < 1e-6 and abs(v - 456.0) < 1e-6


def test_path_and_depth_colours():
    segs, cols = path_segments(np.array([[0, 0], [1, 0], [2, 0]]), ["green", "red"])
    assert segs.shape == (2, 2, 3)
    assert (cols[0, 0] == zone_colours([0])[0]).all() and (cols[1, 0] == zone_colours([2])[0]).all()
    d = np.array([[0, 1000], [3000, 6000]], np.uint16)
    rgb = depth_colormap(d)
    assert (rgb[0, 0] == 0).all() and rgb[1, 1].any()  # no return is black


@needs_shared
def test_bag_replay_feeds_the_pipeline():
    """A real recorded bag (fiducials, colour + camera info) as the Live map's source."""
    from app.live.bag_replay import BagReplay

    bag = REALDATA / "bags" / "fiducials" / "aruco_images.bag"
    if not bag.is_file():
        pytest.skip(f"{bag} not present")
    replay = BagReplay(str(bag), fps=5.0)
    results = [replay.step() for _ in range(3)]
    assert replay.frames_read == 3
    for r in results:
        assert r.frame.rgb is not None and r.frame.intrinsics is not None
        assert not r.errors, r.errors
        assert r.detection_source.startswith("none")  # no model, no ground truth: said so


def test_pipeline_switches_to_the_active_model(store):
    """Once a detector is activated (as the demo's fine-tune does), the pipeline runs it and
    says so; before, it falls back to ground truth."""
    import torch

    from app.live.sim_drive import SimDrive
    from app.pipeline import ModelDetections, store_detector_loader
    from inference.detection.builders import build_detector
    from inference.detection.checkpoint import save_checkpoint

    torch.set_num_threads(1)
    names = store.classes.names()
    config = {"arch": "context", "backbone": "mobilenet_v3", "num_classes": len(names) + 1,
              "min_size": 240, "max_size": 320, "box_score_thresh": 0.0}
    model = build_detector(**config)
    ckpt = save_checkpoint(Path(store.media_dir) / "models" / "t.pt", model, classes=names,
                           config=config)
    detect = ModelDetections(active=lambda: store.models.active("detector"),
                             load=store_detector_loader(store), score_threshold=0.0,
                             check_every_s=0.0)
    drive = SimDrive(seed=1, fps=10.0, detect_stage=detect)
    assert drive.step().detection_source == GROUND_TRUTH
    mid = store.models.add("detector", "context", "mobilenet_v3", names, str(ckpt), name="tiny")
    store.models.activate(mid)
    res = drive.step()
    assert not res.errors, res.errors
    assert res.detection_source == "model tiny"
    assert all(d["class_name"] in names and len(d["box"]) == 4 for d in res.detections)


def _obstacle_distance(drive, res) -> np.ndarray:
    """Each obstacle point's distance (m) to the nearest occupied map cell or hazard disc."""
    from scipy.ndimage import distance_transform_edt

    g = drive.grid
    occ = g.data > 50
    dt = distance_transform_edt(~occ) * g.resolution
    pts = res.obstacle_points
    ij = np.floor((pts[:, :2] - np.array(g.origin[:2])) / g.resolution).astype(int)
    inside = (ij >= 0).all(1) & (ij[:, 0] < occ.shape[1]) & (ij[:, 1] < occ.shape[0])
    d = np.full(len(pts), np.inf)
    d[inside] = dt[ij[inside, 1], ij[inside, 0]]
    for h in res.hazards:
        d = np.minimum(d, np.hypot(pts[:, 0] - h.x, pts[:, 1] - h.y) - h.radius)
    return d


def test_stixels_become_floor_obstacle_points_on_the_map():
    """The pipeline's stixel stage: without a stixels model, the simulator's ground-truth rows
    (labelled so), each turned through its depth into a map point at the obstacle's foot:
    on the floor, and on an occupied map cell or a hazard's disc."""
    from app.live.sim_drive import SimDrive

    drive = SimDrive(seed=0, fps=10.0, camera=True)
    for _ in range(4):
        res = drive.step()
        assert not res.errors, res.errors
        assert res.stixel_source == GROUND_TRUTH and res.stixel_rows == res.frame.stixels
        pts = res.obstacle_points
        assert len(pts) >= 0.5 * sum(r is not None for r in res.stixel_rows) and len(pts) > 0
        assert np.all(np.abs(pts[:, 2]) < 0.05)  # the foot: where the obstacle meets the floor
        assert np.mean(_obstacle_distance(drive, res) < 0.3) >= 0.9
    # what the Live map draws: the points as one point cloud in the real viser scene
    import viser

    from app.live.view import live_view
    from app.ui.live_scene import LiveScene

    view = live_view(drive, [drive.pose[:2]], res)
    np.testing.assert_allclose(view.obstacle_xyz, pts, atol=1e-5)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        live = LiveScene(server.scene)
        live.update(view)
        node = live.h.obstacles
        assert node.visible and node.name == sn.LIVE_STIXELS
        np.testing.assert_allclose(node.points, pts, atol=0.02)  # viser keeps points as float16
        view.obstacle_xyz = np.zeros((0, 3), np.float32)
        live.update(view)
        assert not node.visible  # a frame without stixels hides them
    finally:
        server.stop()


def _floor_model():
    """A random-init StixelNet reading depth against the floor, calling every stripe an obstacle."""
    import torch

    from inference.stixels.model import StixelConfig, StixelNet

    torch.manual_seed(0)
    return StixelNet(StixelConfig(depth_input="floor_ratio", threshold=0.0)).eval()


def _save_stixel_model(net, path: Path) -> Path:
    """`net` as a StixelNet checkpoint file, as training writes it (the parts loading reads)."""
    from inference.stixels.train import ARCH, save_checkpoint

    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, {"arch": ARCH, "task": "stixels", "config": net.config.to_dict(),
                           "state_dict": net.state_dict()})
    return path


def _active_stixels(store):
    """The Live map's stixels stage on the store's active stixels model, checked every frame."""
    from app.pipeline import Stixels, store_stixel_loader

    return Stixels(active=lambda: store.models.active("stixels"), load=store_stixel_loader(store),
                   check_every_s=0.0)


def test_pipeline_runs_the_active_stixel_model_with_its_depth(store):
    """Once a stixels model is active, the stage runs it (a depth-input model gets the frame's
    depth, mount and intrinsics) and says so; its rows are the model's on that frame."""
    import torch

    from app.live.sim_drive import SimDrive
    from inference.depth import to_metres
    from inference.stixels.data import sensor_depth_m
    from inference.stixels.model import predict_rows

    torch.set_num_threads(1)
    net = _floor_model()
    path = _save_stixel_model(net, Path(store.media_dir) / "models" / "stix.pt")
    stage = _active_stixels(store)
    drive = SimDrive(seed=1, fps=10.0, stixel_stage=stage)
    assert drive.step().stixel_source == GROUND_TRUTH
    mid = store.models.add("stixels", "stixelnet", None, [], str(path), name="deep")
    store.models.activate(mid)
    res = drive.step()
    assert not res.errors, res.errors
    assert res.stixel_source == "model deep" and len(res.stixel_rows) == 32
    # the model reads depth converted as in training (`sensor_depth_m`: only 0 is no return),
    # not the pipeline's ranged `to_metres`, which drops returns beyond 10 m: a frame with some
    from dataclasses import replace

    from app.pipeline import FramePipeline

    far = res.frame.depth.copy()
    far[400:, ::2] = 10500
    f = replace(res.frame, depth=far)
    res = FramePipeline([("stixels", stage)])(f)
    assert not res.errors, res.errors
    with torch.inference_mode():
        want = predict_rows(net, f.rgb, depth=sensor_depth_m(f.depth), mount=f.mount, intrinsics=f.intrinsics)[0]
        ranged = predict_rows(net, f.rgb, depth=to_metres(f.depth), mount=f.mount, intrinsics=f.intrinsics)[0]
    assert res.stixel_rows == want.as_store_rows()
    assert not np.array_equal(want.probs, ranged.probs)  # (so the check above can tell them apart)
    assert 0 < len(res.obstacle_points) <= sum(r is not None for r in res.stixel_rows)


def test_a_floor_model_on_a_guessed_mount_or_a_broken_checkpoint_says_so(store, tmp_path):
    """A real source without --camera-* or /tf_static has only the default mount: a model
    that reads depth against the floor refuses to run on it, with the fix in the message. A
    checkpoint that cannot be loaded is reported on every frame (and retried), while the
    frame's ground-truth rows, where there are any, still reach the map."""

    from app.live.sim_drive import SimDrive
    from app.pipeline import Frame, FramePipeline

    net = _floor_model()
    path = _save_stixel_model(net, Path(store.media_dir) / "models" / "floor.pt")
    store.models.activate(store.models.add("stixels", "stixelnet", None, [], str(path), name="floor"))
    stage = _active_stixels(store)
    sim = SimDrive(seed=2, fps=10.0).frame()
    guessed = Frame(t=0.0, pose=(0.0, 0.0, 0.0), rgb=sim.rgb, depth=sim.depth, intrinsics=sim.intrinsics,
                    mount=sim.mount, mount_known=False)
    res = FramePipeline([("stixels", stage)])(guessed)
    assert "needs the camera mount" in res.errors["stixels"] and "--camera-height" in res.errors["stixels"]
    assert res.stixel_rows is None and len(res.obstacle_points) == 0
    assert not FramePipeline([("stixels", stage)])(sim).errors  # the same frame with its mount: runs

    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    store.models.activate(store.models.add("stixels", "stixelnet", None, [], str(bad), name="broken"))
    for _ in range(2):
        res = FramePipeline([("stixels", stage)])(sim)
        assert "could not be loaded" in res.errors["stixels"]
        assert res.stixel_source == GROUND_TRUTH and res.stixel_rows == sim.stixels and len(res.obstacle_points)
    _save_stixel_model(net, bad)
    res = FramePipeline([("stixels", stage)])(sim)  # mended: picked up at the next check
    assert not res.errors and res.stixel_source == "model broken"
