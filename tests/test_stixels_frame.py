"""StixelNet's optional image-level context (`frame_context`): every stripe's classifier also
sees a vector summarising the whole frame's band, from the stripes' own conv maps ("stripes"
encoder) or a small conv over the whole band ("band"). Off (0) is the per-stripe model exactly,
and old checkpoints load with it off; on, a stripe's output depends on the frame's other
stripes; "stripes" training batches are whole frames with one band shift per frame, "band"
samples get their own frame's band at their own shift (the crop equals inference's); the
setting survives a save and load and reaches the stored model from the job and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from inference.stixels.data import data_from_arrays, floor_only, sample_frames
from inference.stixels.model import StixelConfig, StixelError, StixelNet, predict_rows
from inference.stixels.train import (
    TrainSettings,
    augment,
    load_checkpoint,
    save_checkpoint,
    train_stixelnet,
)
from tests.test_stixels_data import synthetic_frames
from tests.test_stixels_jobs import TINY, _fill, _work

SMALL = dict(conv=((8, 3), (16, 3)), fc=(32, 16))
ON = StixelConfig(**SMALL, frame_context=8, frame_encoder="stripes")
BAND = StixelConfig(**SMALL, frame_context=8, frame_encoder="band")


def test_off_is_the_old_model_and_old_checkpoints_load_off(tmp_path) -> None:
    """A checkpoint saved before the setting existed (no key) loads with it off, with the same
    parameters as before (no extra module) and identical outputs."""
    cfg = StixelConfig(**SMALL)
    assert cfg.frame_context == 0
    torch.manual_seed(0)
    net = StixelNet(cfg).eval()
    assert not any(k.startswith("frame_proj") for k in net.state_dict())
    old = cfg.to_dict()
    del old["frame_context"]
    p = tmp_path / "old.pt"
    save_checkpoint(p, {"arch": "stixelnet", "task": "stixels", "config": old, "state_dict": net.state_dict()})
    model, _ = load_checkpoint(p)
    assert model.config.frame_context == 0 and model.frame_proj is None
    frames = synthetic_frames(2, seed=3)[0]
    for a, b in zip(predict_rows(model, frames), predict_rows(net, frames), strict=True):
        np.testing.assert_array_equal(a.probs, b.probs)
    # any batch size is fine when off: stripes are independent
    assert net(torch.zeros(5, 3, *cfg.input_size)).shape == (5, cfg.n_bins)
    # a frame-context checkpoint from before `frame_encoder` existed used the stripes' maps
    torch.manual_seed(0)
    first = StixelNet(ON).eval()
    cfg1 = ON.to_dict()
    del cfg1["frame_encoder"]
    save_checkpoint(p, {"arch": "stixelnet", "task": "stixels", "config": cfg1, "state_dict": first.state_dict()})
    model, _ = load_checkpoint(p)
    assert model.config == ON
    np.testing.assert_array_equal(predict_rows(model, frames[0])[0].probs, predict_rows(first, frames[0])[0].probs)


def test_frame_vector_carries_the_other_stripes() -> None:
    """Changing stripes 20-31 (far outside stripe 3's window) changes stripe 3's output with the
    context on and leaves it bit-identical with it off; a batch that is not whole frames is
    refused when on."""
    frame = synthetic_frames(1, seed=4)[0][0]
    other = frame.copy()
    other[280:, 400:] = 255 - other[280:, 400:]
    for width, enc, changes in ((0, "band", False), (8, "stripes", True), (8, "band", True)):
        torch.manual_seed(1)
        net = StixelNet(StixelConfig(**SMALL, frame_context=width, frame_encoder=enc)).eval()
        if net.frame_proj is not None:  # at init the vector's effect is tiny; make it plain
            with torch.no_grad():
                net.frame_proj[0].weight.mul_(30.0)
                net.classifier[1].weight[:, -width:].mul_(30.0)
        a, b = predict_rows(net, [frame, other])
        diff = float(np.abs(a.probs[3] - b.probs[3]).max())
        assert (diff > 1e-6) if changes else (diff == 0.0), (width, enc, diff)
        # stripes are per frame: frame 2's change does not reach frame 1 through the batch
        np.testing.assert_allclose(predict_rows(net, frame)[0].probs, a.probs, rtol=1e-5, atol=1e-6)
    with pytest.raises(StixelError, match="whole frames"):
        StixelNet(ON)(torch.zeros(31, 3, *ON.input_size))
    with pytest.raises(StixelError, match="halved band"):
        StixelNet(BAND)(torch.zeros(32, 3, *BAND.input_size))
    with pytest.raises(StixelError, match="one per frame"):
        StixelNet(BAND)(torch.zeros(31, 3, *BAND.input_size), torch.zeros(2, 3, 100, 320))
    with pytest.raises(StixelError, match="frame_encoder"):
        StixelConfig(frame_encoder="rois")
    with pytest.raises(StixelError, match="frame_context"):
        StixelConfig(frame_context=-1)


def test_training_batches_are_whole_frames_with_one_shift_each() -> None:
    frames, labels = synthetic_frames(6, seed=2)
    data = data_from_arrays(frames, labels, ON)
    rng = np.random.default_rng(0)
    s = ON.n_stripes
    for _ in range(20):
        ii, ss, tops = sample_frames(data, 3, rng)
        assert len(ii) == 3 * s
        for f in range(3):
            blk = slice(f * s, (f + 1) * s)
            assert len(set(ii[blk])) == 1 and len(set(tops[blk])) == 1
            np.testing.assert_array_equal(ss[blk], np.arange(s))
            top = tops[f * s]
            assert top % 2 == 0 and 0 <= top <= ON.image_height - ON.band_height
            y = data.targets(ii[blk], ss[blk], tops[blk]).numpy()
            assert np.isfinite(y).any()  # the anchor stripe's foot is in the frame's band
            # floor-only stripes: free, or the band below the foot; never one with a target
            fo = floor_only(data, ii[blk], ss[blk], tops[blk])
            assert not (fo & np.isfinite(y)).any()
            lab = data.labels[ii[blk], ss[blk]]
            np.testing.assert_array_equal(fo, ~np.isfinite(lab) | (np.nan_to_num(lab, nan=-1) < top))
    # the augmentations draw per frame: a frame is mirrored as a whole and lit alike
    x = data.batch(*sample_frames(data, 6, rng))
    xm = augment(x, np.random.default_rng(1), TrainSettings(mirror=True), group=s)
    kinds = []
    for f in range(6):
        blk = slice(f * s, (f + 1) * s)
        same, flip = torch.equal(xm[blk], x[blk]), torch.equal(xm[blk], x[blk].flip(3))
        assert same or flip
        kinds.append(flip)
    assert any(kinds) and not all(kinds)
    xp = augment(x, np.random.default_rng(2), TrainSettings(photometric=0.3), group=s)
    for f in range(6):
        blk = slice(f * s, (f + 1) * s)
        assert _joint_fit_residual(xp[blk], x[blk]) < 1e-5  # one gain and offset per channel
    # per stripe (group 1) the stripes of a frame get their own draws, which one fit cannot explain
    xq = augment(x, np.random.default_rng(2), TrainSettings(photometric=0.3))
    assert _joint_fit_residual(xq[:s], x[:s]) > 1e-3


def _joint_fit_residual(xa: torch.Tensor, x: torch.Tensor) -> float:
    """Largest per-channel rms residual of one least-squares (gain, offset) mapping every
    stripe's x to xa, over pixels not clipped by the augmentation."""
    worst = 0.0
    for c in range(3):
        a, b = xa[:, c].flatten().double(), x[:, c].flatten().double()
        ok = (a > -0.5 + 1e-4) & (a < 0.5 - 1e-4)
        a, b = a[ok], b[ok]
        design = torch.stack([b, torch.ones_like(b)], dim=1)
        sol = torch.linalg.lstsq(design, a[:, None]).solution
        worst = max(worst, float(((design @ sol)[:, 0] - a).pow(2).mean().sqrt()))
    return worst


def test_band_training_crop_equals_inference_crop_and_augments_in_pairs() -> None:
    """The "band" encoder's training input (each sample's frame at its band shift) is the
    band inference cuts, scoring (`canonical_probs`) agrees with `predict_rows`, and a
    mirrored / relit sample has its band mirrored / relit with it."""
    from inference.stixels.evaluate import canonical_probs
    from inference.stixels.model import band_tensor, half_band
    from inference.stixels.train import augment_pair

    frames, labels = synthetic_frames(3, seed=9)
    data = data_from_arrays(frames, labels, BAND)
    for top in (280, 0, 130):
        b = data.bands(np.array([2, 0]), np.array([top, top]))
        np.testing.assert_array_equal(b[0].numpy(), band_tensor(half_band(frames[2], BAND, top))[0].numpy())
        np.testing.assert_array_equal(b[1].numpy(), band_tensor(half_band(frames[0], BAND, top))[0].numpy())
    torch.manual_seed(0)
    net = StixelNet(BAND).eval()
    np.testing.assert_allclose(canonical_probs(net, data), np.stack([p.probs for p in predict_rows(net, frames)]),
                               rtol=1e-5, atol=1e-6)
    ii, ss, tops = np.array([0, 1, 2, 0, 1, 2]), np.array([0, 5, 9, 31, 4, 7]), np.array([280, 0, 130, 100, 200, 280])
    x, band = data.batch(ii, ss, tops), data.bands(ii, tops)
    xm, bm = augment_pair(x, band, np.random.default_rng(3), TrainSettings(mirror=True))
    flips = []
    for k in range(len(ii)):
        f = torch.equal(xm[k], x[k].flip(2))
        assert f or torch.equal(xm[k], x[k])
        assert torch.equal(bm[k], band[k].flip(2) if f else band[k])
        flips.append(f)
    assert any(flips) and not all(flips)
    xp, bp = augment_pair(x, band, np.random.default_rng(4), TrainSettings(photometric=0.3))
    for k in range(len(ii)):
        assert _joint_fit_residual(torch.cat([xp[k].flatten(1), bp[k].flatten(1)], 1)[None, :, None],
                                   torch.cat([x[k].flatten(1), band[k].flatten(1)], 1)[None, :, None]) < 1e-5


@pytest.mark.parametrize("cfg", [ON, BAND], ids=["stripes", "band"])
def test_frame_context_model_trains_saves_and_loads(tmp_path, cfg: StixelConfig) -> None:
    torch.set_num_threads(1)
    frames, labels = synthetic_frames(4, seed=6)
    data = data_from_arrays(frames, labels, cfg)
    # batch_size 40 with 32 stripes: one frame per batch for "stripes" (a batch that is not
    # whole frames would be refused by the forward pass), 40 stripes with their bands for "band"
    s = TrainSettings(iterations=6, batch_size=40, eval_every=3, checkpoint_every=3, seed=0, free_weight=0.1,
                      mirror=True, photometric=0.1)
    res = train_stixelnet(data, data, tmp_path / "w", s, cfg)
    model, ck = load_checkpoint(res.best_path)
    assert ck["config"]["frame_context"] == 8 and model.config == cfg
    assert any(k.startswith("frame_proj") for k in ck["state_dict"])
    assert any(k.startswith("band_encoder") for k in ck["state_dict"]) == (cfg.frame_encoder == "band")
    net = StixelNet(cfg).eval()
    net.load_state_dict(ck["state_dict"])
    p = tmp_path / "again.pt"
    save_checkpoint(p, {**ck, "state_dict": model.state_dict()})
    again, _ = load_checkpoint(p)
    for a, b, c in zip(predict_rows(model, frames[:2]), predict_rows(net, frames[:2]), predict_rows(again, frames[:2]),
                       strict=True):
        np.testing.assert_array_equal(a.probs, b.probs)
        np.testing.assert_array_equal(a.probs, c.probs)
    assert "within" in res.metrics


def test_job_and_cli_option_reach_the_stored_model(store, capsys) -> None:
    from app.cli.main import main
    from app.jobs.kinds.perception import stixel_model_for
    from labeling.store import Store

    torch.set_num_threads(1)
    _fill(store)
    j = store.jobs.enqueue("stixel_finetune", {**TINY, "batch_size": 32, "iterations": 6, "frame_context": 4})
    _work(store)
    r = store.jobs.get(j)
    assert r["state"] == "done", r.get("error")
    _, net = stixel_model_for(store, r["result"]["model_id"])
    assert net.config.frame_context == 4 and net.config.frame_encoder == "band" and net.band_encoder is not None
    path = store.path
    store.close()
    args = ["--db", str(path), "stixels", "train", "--iterations", "4", "--batch-size", "32", "--threads", "1",
            "--filters", "4,8", "--fc", "16,8"]
    assert main([*args, "--frame-context", "6", "--frame-encoder", "stripes"]) == 0
    mid = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["model_id"]
    s = Store.open(path, create=False)
    try:
        _, net = stixel_model_for(s, mid)
    finally:
        s.close()
    assert net.config.frame_context == 6 and net.config.frame_encoder == "stripes" and net.band_encoder is None
    assert main([*args, "--frame-context", "-1"]) == 2
    assert "--frame-context" in capsys.readouterr().err


def test_experiment_frame_context_reaches_the_model(tmp_path, capsys) -> None:
    from app.cli.main import main

    torch.set_num_threads(1)
    db = tmp_path / "x.db"
    assert main(["--db", str(db), "experiment", "stixels", "--images", "20", "--iterations", "4", "--threads", "1",
                 "--filters", "4,8", "--fc", "16,8", "--frame-context", "4"]) == 0
    out = capsys.readouterr().out
    js = json.loads(out.strip().splitlines()[-1])
    assert js["frame_context"] == 4 and js["frame_encoder"] == "band"
    assert "frame context 4 (band)," in out.splitlines()[0]
    # the stripes encoder with whole-frame batches of --batch-size // 32 frames (3)
    assert main(["--db", str(db), "experiment", "stixels", "--images", "20", "--iterations", "4", "--threads", "1",
                 "--filters", "4,8", "--fc", "16,8", "--frame-context", "4", "--frame-encoder", "stripes",
                 "--batch-size", "96"]) == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert js["frame_encoder"] == "stripes"
    from labeling.store import Store

    s = Store.open(db, create=False)
    try:
        assert s.models.get(js["model_id"])["config"]["train"]["batch_size"] == 96
    finally:
        s.close()
    assert main(["--db", str(db), "experiment", "stixels", "--images", "20", "--batch-size", "0"]) == 2
