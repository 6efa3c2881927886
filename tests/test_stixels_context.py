"""StixelNet's optional input context (`context_cols`): each stripe's input window is wider than
its output stride (Levi et al.'s overlapping columns). Training crops equal inference crops at
every band height and at the image edges, the window really holds the neighbours' columns, a
context model trains, saves and loads, and a checkpoint saved without the setting loads with
the old (stripe-only) input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from inference.stixels.data import data_from_arrays
from inference.stixels.model import (
    StixelConfig,
    StixelError,
    StixelNet,
    frame_to_stripes,
    halve,
    predict_rows,
)
from inference.stixels.train import TrainSettings, load_checkpoint, save_checkpoint, train_stixelnet
from tests.test_stixels_data import synthetic_frames

CTX = StixelConfig(conv=((8, 3), (16, 3)), fc=(64, 32), context_cols=8)


def test_window_is_stripe_plus_neighbours_with_repeated_edge() -> None:
    f = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    x = frame_to_stripes(f, CTX)
    assert CTX.input_size == (100, 18) and tuple(x.shape) == (32, 3, 100, 18)
    half = halve(f[280:480]) / 255.0 - 0.5
    # stripe 7: halved columns 70 - 4 .. 80 + 4
    np.testing.assert_allclose(x[7, 2].numpy(), half[:, 66:84, 2], atol=1e-6)
    # stripe 0: the first column repeated 4 times on the left, then columns 0..13
    np.testing.assert_allclose(x[0, 0, :, :4].numpy(), np.repeat(half[:, :1, 0], 4, axis=1), atol=1e-6)
    np.testing.assert_allclose(x[0, 0, :, 4:].numpy(), half[:, :14, 0], atol=1e-6)
    # last stripe: columns 306..319 then the last column repeated
    np.testing.assert_allclose(x[31, 1, :, :14].numpy(), half[:, 306:, 1], atol=1e-6)
    np.testing.assert_allclose(x[31, 1, :, 14:].numpy(), np.repeat(half[:, -1:, 1], 4, axis=1), atol=1e-6)
    # without context the window is the stripe alone; the default adds one halved column a side
    assert tuple(frame_to_stripes(f, StixelConfig(context_cols=0)).shape) == (32, 3, 100, 10)
    assert StixelConfig().input_size == (100, 12)


def test_training_crop_equals_inference_crop_with_context() -> None:
    frames, labels = synthetic_frames(2, seed=5)
    data = data_from_arrays(frames, labels, CTX)
    for top in (280, 0, 130):
        x = data.batch(np.array([1] * 32), np.arange(32), np.full(32, top))
        np.testing.assert_allclose(x.numpy(), frame_to_stripes(frames[1], CTX, h_min=top).numpy(), atol=1e-6)


def test_context_must_be_even_and_non_negative() -> None:
    for bad in (-2, 3):
        with pytest.raises(StixelError, match="context_cols"):
            StixelConfig(context_cols=bad)


def test_context_model_trains_saves_and_loads(tmp_path) -> None:
    torch.set_num_threads(1)
    frames, labels = synthetic_frames(4, seed=6)
    data = data_from_arrays(frames, labels, CTX)
    s = TrainSettings(iterations=6, batch_size=8, eval_every=3, checkpoint_every=3, seed=0)
    res = train_stixelnet(data, data, tmp_path / "w", s, CTX)
    model, ck = load_checkpoint(res.best_path)
    assert ck["config"]["context_cols"] == 8 and model.config.input_size == (100, 18)
    pred = predict_rows(model, frames[0])[0]
    assert pred.rows.shape == (32,) and "within" in res.metrics


def test_checkpoint_without_the_setting_loads_stripe_only(tmp_path) -> None:
    """Checkpoints saved before `context_cols` existed have no such key: they must load as
    stripe-only models (input 10 columns) and predict exactly as before."""
    cfg = StixelConfig(conv=((8, 3), (16, 3)), fc=(64, 32), context_cols=0)
    torch.manual_seed(0)
    net = StixelNet(cfg).eval()
    old_config = cfg.to_dict()
    del old_config["context_cols"]
    p = tmp_path / "old.pt"
    save_checkpoint(p, {"arch": "stixelnet", "task": "stixels", "config": old_config, "state_dict": net.state_dict()})
    model, _ = load_checkpoint(p)
    assert model.config.context_cols == 0 and model.config.input_size == (100, 10)
    frame = synthetic_frames(1, seed=7)[0][0]
    np.testing.assert_array_equal(predict_rows(model, frame)[0].probs, predict_rows(net, frame)[0].probs)


def test_a_model_is_scored_on_its_own_windows_whatever_the_data_was_cut_for() -> None:
    """The job's promotion check scores the active model on val data loaded for the new one;
    with another context the windows must be re-cut for the model being scored (this used to
    fail with a shape error once the reference experiment's context differed from the active
    model's), and the result must equal scoring it on data loaded for itself."""
    from inference.stixels.evaluate import canonical_probs, evaluate_model

    frames, labels = synthetic_frames(3, seed=8)
    torch.manual_seed(0)
    narrow = StixelNet(StixelConfig(conv=((8, 3), (16, 3)), fc=(64, 32), context_cols=2)).eval()
    wide_data = data_from_arrays(frames, labels, CTX)
    own_data = data_from_arrays(frames, labels, narrow.config)
    np.testing.assert_array_equal(canonical_probs(narrow, wide_data), canonical_probs(narrow, own_data))
    a, b = evaluate_model(narrow, wide_data), evaluate_model(narrow, own_data)
    assert a["within"] == b["within"] and a["missed"] == b["missed"]
    with pytest.raises(StixelError, match="stripes"):
        canonical_probs(narrow, data_from_arrays(frames, labels, StixelConfig(stripe_width=40)))
