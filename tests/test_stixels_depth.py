"""StixelNet's optional depth input (`StixelConfig.depth_input`): a "floor_ratio" channel
(measured depth over the floor plane's depth at the pixel, from the camera mount) is ~1 on a
rendered floor and below 1 on obstacle faces; "none" is the RGB model exactly and old
checkpoints load as it; the training crop of the channel equals inference's at every band
shift; a depth-input model refuses to run without depth, mount or intrinsics, naming what or
which image is missing; and through the real jobs it learns feet that only depth shows, which
the RGB model cannot, survives a save and load, and predicts into the store."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from inference.camera import CameraMount, Intrinsics
from inference.stixels.data import data_from_arrays, load_stixel_data
from inference.stixels.evaluate import canonical_probs
from inference.stixels.model import (
    StixelConfig,
    StixelError,
    StixelNet,
    depth_feature,
    floor_depth,
    frame_to_stripes,
    predict_rows,
)
from inference.stixels.train import load_checkpoint, save_checkpoint
from tests.test_stixels_data import synthetic_frames
from tests.test_stixels_jobs import _work

SMALL = dict(conv=((8, 3), (16, 3)), fc=(32, 16))
FR = StixelConfig(**SMALL, depth_input="floor_ratio")
INTR = Intrinsics.d435i()
MOUNT = CameraMount(0.6, 0.2)


@pytest.fixture(scope="module")
def sim_frames():
    """Three frames rendered by the project's simulator (z-buffer depth of its floor, stairs,
    walkways and furniture), with which surface each pixel's depth measured."""
    from maps.sim.dataset import DatasetOptions, ViewPlanner, dataset_frame
    from maps.sim.sim import Simulator
    from maps.sim.world import build_world

    world = build_world(3)
    sim, planner = Simulator(world), ViewPlanner(world)
    return [dataset_frame(sim, planner, 3, i, cls, DatasetOptions())[0]
            for i, cls in enumerate(("staircase", "furniture", "moving_walkway"))]


def sensor_m(frame) -> np.ndarray:
    """The frame's sensor depth (uint16 mm with noise and dropouts, what the store keeps) in
    metres, 0 = no return."""
    return frame.depth.astype(np.float32) / 1000.0


def test_floor_ratio_is_one_on_the_rendered_floor_and_below_on_obstacles(sim_frames) -> None:
    from maps.sim.world import CEILING_ID, FLOOR_ID

    floor_r, exact_r, obst_r = [], [], []
    for f in sim_frames:
        r = depth_feature(sensor_m(f), FR, f.mount, f.intrinsics) * 2.0  # channel full scale is ratio 2
        measured = f.depth > 0
        floor = (f.surface_ids == FLOOR_ID) & measured
        floor_r.append(r[floor])
        # the renderer's noise-free z-buffer: the floor plane's depth from the mount, exactly
        exact_r.append((depth_feature(f.depth_m, FR, f.mount, f.intrinsics) * 2.0)[floor])
        band = np.zeros_like(measured)
        band[FR.h_min:] = True  # obstacle faces in the floor band, all below the horizon here
        obst_r.append(r[(f.surface_ids > CEILING_ID) & measured & band])
        assert (r[~measured] == 0).all()  # no return reads 0
    floor_r, exact_r, obst_r = np.concatenate(floor_r), np.concatenate(exact_r), np.concatenate(obst_r)
    assert len(floor_r) > 100_000 and len(obst_r) > 10_000
    assert np.abs(exact_r - 1.0).max() < 1e-3
    # the sensor's noise (sigma ~ 0.25% z^2) moves it a little
    assert np.median(np.abs(floor_r - 1.0)) < 0.005 and np.percentile(np.abs(floor_r - 1.0), 99) < 0.05
    assert np.median(obst_r) < 0.9 and np.percentile(obst_r, 90) < 0.99
    # above the horizon the floor is never met: 0 whatever the depth says
    hz = floor_depth(INTR, MOUNT)
    up = ~np.isfinite(hz)
    assert up[:50].all() and not up[300:].any()
    r = depth_feature(np.full((480, 640), 3.0, np.float32), FR, MOUNT, INTR)
    assert (r[up] == 0).all() and (r[~up] > 0).all()


def test_none_is_the_rgb_model_and_old_checkpoints_load_as_none(tmp_path) -> None:
    cfg = StixelConfig(**SMALL)
    assert cfg.depth_input == "none" and cfg.in_channels == 3
    torch.manual_seed(0)
    net = StixelNet(cfg).eval()
    assert net.features[0].in_channels == 3
    old = cfg.to_dict()
    del old["depth_input"]
    p = tmp_path / "old.pt"
    save_checkpoint(p, {"arch": "stixelnet", "task": "stixels", "config": old, "state_dict": net.state_dict()})
    model, _ = load_checkpoint(p)
    assert model.config == cfg
    frames = synthetic_frames(2, seed=3)[0]
    depth = np.full((480, 640), 2.0, np.float32)
    ref = predict_rows(net, frames)
    for a, b in zip(predict_rows(model, frames, depth=[depth, depth], mount=MOUNT, intrinsics=INTR), ref, strict=True):
        np.testing.assert_array_equal(a.probs, b.probs)  # the RGB model ignores depth given to it
    # same seed, same parameters as a config without the field: the weights are drawn alike
    torch.manual_seed(0)
    assert all(torch.equal(a, b) for a, b in zip(StixelNet(StixelConfig.from_dict(old)).state_dict().values(),
                                                 net.state_dict().values(), strict=True))
    torch.manual_seed(0)
    assert StixelNet(FR).features[0].in_channels == 4
    with pytest.raises(StixelError, match="depth_input must be one of"):
        StixelConfig(depth_input="lidar")


def test_training_crop_of_the_depth_channel_equals_inference_at_every_shift(sim_frames) -> None:
    f = sim_frames[2]
    data = data_from_arrays([f.rgb], [f.stixels], FR, [sensor_m(f)], [f.mount], f.intrinsics)
    assert data.images.shape == (1, 240, 320, 4) and data.images.dtype == np.uint8
    for top in (280, 0, 130, 176):
        crop = data.batch(np.zeros(32, int), np.arange(32), np.full(32, top))
        ref = frame_to_stripes(f.rgb, FR, top, sensor_m(f), f.mount, f.intrinsics)
        torch.testing.assert_close(crop, ref, rtol=0, atol=0)
    torch.manual_seed(0)
    net = StixelNet(FR).eval()
    np.testing.assert_allclose(canonical_probs(net, data)[0],
                               predict_rows(net, f.rgb, depth=sensor_m(f), mount=f.mount, intrinsics=f.intrinsics)[0].probs,
                               rtol=1e-5, atol=1e-6)
    # the RGB channels are the RGB model's input exactly
    rgb_only = data_from_arrays([f.rgb], [f.stixels], StixelConfig(**SMALL))
    np.testing.assert_array_equal(rgb_only.images, data.images[..., :3])


def test_a_depth_model_without_depth_says_what_is_missing(store) -> None:
    net = StixelNet(FR).eval()
    frame = synthetic_frames(1, seed=1)[0][0]
    with pytest.raises(StixelError, match="depth image"):
        predict_rows(net, frame)
    with pytest.raises(StixelError, match="camera mount and intrinsics"):
        predict_rows(net, frame, depth=np.ones((480, 640), np.float32))
    with pytest.raises(StixelError, match="intrinsics"):
        predict_rows(net, frame, depth=np.ones((480, 640), np.float32), mount=MOUNT)
    iid = store.images.add(frame, split="train", source="synthetic")
    store.stixels.replace(iid, [300] * 32)
    with pytest.raises(StixelError, match=f"image {iid} has no depth"):
        load_stixel_data(store, [iid], FR)
    frame2 = synthetic_frames(1, seed=2)[0][0]
    iid2 = store.images.add(frame2, split="train", source="synthetic", depth=np.ones((480, 640), np.float32),
                           intrinsics=INTR.to_dict())
    store.stixels.replace(iid2, [300] * 32)
    with pytest.raises(StixelError, match=f"image {iid2} has no camera mount"):
        load_stixel_data(store, [iid2], FR)
    # "depth" needs no mount; the RGB model needs neither
    assert load_stixel_data(store, [iid2], StixelConfig(**SMALL, depth_input="depth")).images.shape[3] == 4
    assert load_stixel_data(store, [iid, iid2], StixelConfig(**SMALL)).images.shape[3] == 3
    j = store.jobs.enqueue("stixel_finetune", {"depth_input": "floor_ratio", "iterations": 2, **_sizes()})
    _work(store)
    r = store.jobs.get(j)
    assert r["state"] == "failed" and f"image {iid}" in r["error"] and "depth" in r["error"]


def _sizes() -> dict:
    return {"conv": [[8, 3], [16, 3]], "fc": [32, 16], "threads": 1}


def _depth_only_frames(n: int, seed: int):
    """Frames whose RGB is the same noise everywhere (no cue to the foot) and whose depth has an
    upright face at its foot's floor depth above the foot row: only depth shows the obstacle."""
    rng = np.random.default_rng(seed)
    zf = floor_depth(INTR, MOUNT)
    out = []
    for _ in range(n):
        rgb = rng.integers(60, 200, (480, 640, 3), dtype=np.uint8)
        d = np.array(zf)
        rows: list[int | None] = []
        while len(rows) < 32:
            run = int(rng.integers(2, 6))
            y = None if rng.random() < 0.15 else int(rng.integers(290, 470))
            for k in range(len(rows), min(32, len(rows) + run)):
                if y is not None:
                    d[:y, k * 20 : (k + 1) * 20] = zf[y, k * 20]
                rows.append(y)
        out.append((rgb, d, rows))
    return out


def test_depth_model_learns_what_rgb_cannot_through_the_jobs_and_cli(store, capsys) -> None:
    from app.cli.main import main

    torch.set_num_threads(1)
    for k, (rgb, d, rows) in enumerate(_depth_only_frames(16, seed=1)):
        iid = store.images.add(rgb, split="train" if k < 12 else ("val" if k < 15 else "test"), source="synthetic",
                              depth=d, depth_scale=1000.0, intrinsics=INTR.to_dict(), meta={"mount": MOUNT.to_dict()})
        store.stixels.replace(iid, rows)
    train = {**_sizes(), "iterations": 500, "batch_size": 32, "lr": 3e-3, "eval_every": 250,
             "checkpoint_every": 250, "threshold": 0.0}
    jd = store.jobs.enqueue("stixel_finetune", {**train, "depth_input": "floor_ratio"})
    jr = store.jobs.enqueue("stixel_finetune", train)
    _work(store)
    rd, rr = store.jobs.get(jd), store.jobs.get(jr)
    assert rd["state"] == "done", rd.get("error")
    assert rr["state"] == "done", rr.get("error")
    # val metrics of each job (threshold 0: every stripe gets a row, so within is row accuracy)
    assert rd["result"]["within"] > 0.3 and rr["result"]["within"] < 0.1, (rd["result"], rr["result"])
    assert rd["result"]["mse_px2"] < 0.1 * rr["result"]["mse_px2"]
    mid = rd["result"]["model_id"]
    # the promotion check scored the depth model on its own depth input (it stays active)
    assert store.models.active("stixels")["id"] == mid and not rr["result"]["promoted"]
    assert store.models.get(mid)["config"]["model"]["depth_input"] == "floor_ratio"
    from app.jobs.kinds.perception import checkpoint_path

    net, _ = load_checkpoint(checkpoint_path(store, store.models.get(mid)))
    assert net.config.depth_input == "floor_ratio" and net.features[0].in_channels == 4
    # predict job: reads each image's depth and mount, stores rows beside the human ones
    j = store.jobs.enqueue("stixels", {"model_id": mid, "split": "test"})
    _work(store)
    r = store.jobs.get(j)
    assert r["state"] == "done", r.get("error")
    assert r["result"]["images"] == 1 and r["result"]["skipped_no_depth"] == 0
    test_id = store.images.ids(split="test")[0]
    got, want = store.stixels.of_image(test_id, source=f"model:{mid}"), store.stixels.of_image(test_id)
    close = [g is not None and w is not None and abs(g - w) <= 8 for g, w in zip(got, want, strict=True)]
    assert sum(close) >= 8  # noise RGB: these rows came from the depth channel
    # an image without depth is skipped and named, not a crash
    lone = store.images.add(synthetic_frames(1, seed=9)[0][0], split="test", source="synthetic")
    j = store.jobs.enqueue("stixels", {"model_id": mid, "split": "test"})
    _work(store)
    r = store.jobs.get(j)
    assert r["state"] == "done" and r["result"]["skipped_no_depth"] == 1
    assert f"image {lone} has no depth" in (r.get("log") or "")
    # CLI: eval reads depth for the depth model; train takes --depth-input
    capsys.readouterr()
    assert main(["--db", str(store.path), "stixels", "eval", "--model", str(mid), "--split", "val", "--json"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["within"] == pytest.approx(rd["result"]["within"])
    assert main(["--db", str(store.path), "stixels", "train", "--iterations", "3", "--threads", "1", "--filters", "8,16",
                 "--fc", "32,16", "--depth-input", "floor_ratio", "--mount-jitter", "0.02,0.5", "--no-promote"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert store.models.get(out["model_id"])["config"]["model"]["depth_input"] == "floor_ratio"
    assert main(["--db", str(store.path), "stixels", "train", "--iterations", "3", "--depth-input", "depth",
                 "--mount-jitter", "0.02,0.5"]) != 0  # the jitter is for floor_ratio's mount only


def test_mount_jitter_moves_the_training_floor_ratio_only(store, sim_frames) -> None:
    """Training-only mount error: each image's floor_ratio channel is computed with its mount
    off by a seeded draw (the floor's ratio leaves 1 by a few percent), RGB and labels stay."""
    from maps.sim.dataset import write_frame
    from maps.sim.world import FLOOR_ID

    ids = [write_frame(store, f, split="train", name=f"f{k}.png", meta={"mount": f.mount.to_dict()})[0]
           for k, f in enumerate(sim_frames)]
    exact = load_stixel_data(store, ids, FR)
    a = load_stixel_data(store, ids, FR, mount_jitter=(0.04, np.radians(1.5)), seed=3)
    b = load_stixel_data(store, ids, FR, mount_jitter=(0.04, np.radians(1.5)), seed=3)
    c = load_stixel_data(store, ids, FR, mount_jitter=(0.04, np.radians(1.5)), seed=4)
    np.testing.assert_array_equal(a.images, b.images)
    assert not np.array_equal(a.images[..., 3], c.images[..., 3])
    np.testing.assert_array_equal(a.images[..., :3], exact.images[..., :3])
    np.testing.assert_array_equal(a.labels, exact.labels)
    shifts = []
    for k, f in enumerate(sim_frames):
        floor = (f.surface_ids == FLOOR_ID)[::2, ::2] & (exact.images[k, ..., 3] > 0)
        r0 = exact.images[k, ..., 3][floor] / 127.5
        r1 = a.images[k, ..., 3][floor] / 127.5
        assert abs(np.median(r0) - 1.0) < 0.01
        shifts.append(abs(np.median(r1) - 1.0))
    assert 0.005 < max(shifts) < 0.2, shifts
    with pytest.raises(StixelError, match=">= 0"):
        load_stixel_data(store, ids, FR, mount_jitter=(-0.01, 0.0))
    for bad in ({"depth_input": "floor_ratio", "mount_jitter": "lots"}, {"mount_jitter": [0.02, 0.5]}):
        j = store.jobs.enqueue("stixel_finetune", {**bad, "iterations": 2, **_sizes()})
        _work(store)
        r = store.jobs.get(j)
        assert r["state"] == "failed" and "mount_jitter" in r["error"], r.get("error")
