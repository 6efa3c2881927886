"""StixelNet input cutting, forward shapes and decoding (row = (h_max-h_min)/N k + h_min)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from inference.stixels.model import (
    StixelConfig,
    StixelError,
    StixelNet,
    decode,
    frame_to_stripes,
    halve,
    predict_rows,
)


def test_stripes_are_the_halved_band_cut_in_columns() -> None:
    cfg = StixelConfig(context_cols=0)  # the stripe alone (the default's context: test_stixels_context)
    rng = np.random.default_rng(0)
    f = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    x = frame_to_stripes(f, cfg)
    assert tuple(x.shape) == (32, 3, 100, 10)
    half = halve(f[280:480])
    assert half.shape == (100, 320, 3)
    # stripe 7, channel 1 is columns 70..79 of the halved band, scaled to [-0.5, 0.5]
    np.testing.assert_allclose(x[7, 1].numpy(), half[:, 70:80, 1] / 255.0 - 0.5, atol=1e-6)
    # halving is a 2x2 mean
    assert abs(int(half[3, 5, 0]) - f[286:288, 10:12, 0].mean()) <= 0.5


def test_forward_shapes_default_and_custom_sizes() -> None:
    torch.manual_seed(0)
    m = StixelNet().eval()
    assert tuple(m(torch.zeros(32, 3, 100, 12)).shape) == (32, 50)
    cfg = StixelConfig(h_min=240, h_max=480, n_bins=30, stripe_width=16, conv=((8, 3), (12, 3)), fc=(64, 32),
                       context_cols=0)
    m2 = StixelNet(cfg).eval()
    assert cfg.n_stripes == 40 and cfg.input_size == (120, 8)
    assert tuple(m2(torch.zeros(5, 3, 120, 8)).shape) == (5, 30)
    with pytest.raises(StixelError, match=r"\(B, 3, 120, 8\)"):
        m2(torch.zeros(5, 3, 100, 10))
    with pytest.raises(StixelError, match="h_min"):
        StixelConfig(h_min=400, h_max=300)


def test_decode_rows_columns_and_threshold() -> None:
    cfg = StixelConfig()
    p = np.full((32, 50), 0.5 / 49)
    p[:, 10] = 0.5  # bin 10 -> row 4 * 10 + 280 = 320
    p[3] = 1 / 50  # flat: below threshold -> free
    pred = decode(p, cfg)
    assert pred.rows[0] == 320.0 and np.isnan(pred.rows[3])
    assert pred.cols[0] == 10.0 and pred.cols[31] == 630.0  # u = w s - w/2
    rows = pred.as_store_rows()
    assert rows[0] == 320 and rows[3] is None
    assert np.isnan(decode(p, cfg, threshold=0.6).rows).all()


def test_predict_rows_one_batch_per_frame_list() -> None:
    torch.manual_seed(0)
    m = StixelNet()
    frames = [np.zeros((480, 640, 3), np.uint8), np.full((480, 640, 3), 200, np.uint8)]
    preds = predict_rows(m, frames, threshold=0.0)
    assert len(preds) == 2 and preds[0].rows.shape == (32,)
    assert np.all((preds[1].rows >= 280) & (preds[1].rows < 480))
    np.testing.assert_allclose(preds[0].probs.sum(axis=1), 1.0, atol=1e-5)
    assert m.training  # predict does not leave the model in eval mode
    with pytest.raises(StixelError, match="expects 640x480"):
        predict_rows(m, np.zeros((240, 320, 3), np.uint8))


def test_pl_readout_is_the_sub_bin_row_between_the_two_best_adjacent_bins() -> None:
    cfg = StixelConfig(readout="pl")
    p = np.full((3, 50), 0.0)
    p[0, 10], p[0, 11] = 0.6, 0.4  # row 320 + 4 * 0.4 = 321.6 (bin readout: 320)
    p[1, 20], p[1, 19], p[1, 21] = 0.5, 0.3, 0.2  # neighbour above is the more probable one
    p[2, 49], p[2, 48] = 0.9, 0.1  # last bin: its only neighbour is 48
    pred = decode(p, cfg)
    np.testing.assert_allclose(pred.rows, [321.6, 360.0 - 4 * 0.3 / 0.8, 476.0 - 4 * 0.1], atol=1e-9)
    assert decode(p, cfg, readout="bin").rows.tolist() == [320.0, 360.0, 476.0]
    # the free decision does not depend on the readout
    for how in ("bin", "pl"):
        assert np.isnan(decode(p, cfg, threshold=0.55, readout=how).rows).tolist() == [False, True, False]
    with pytest.raises(StixelError, match="readout"):
        StixelConfig(readout="mean")
