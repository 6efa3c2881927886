"""Training augmentation beyond the band shift (`TrainSettings.mirror`, `photometric`,
`bottom_weight`): a mirrored window is exactly the mirrored scene's window with the same label,
photometric jitter stays in the pixel range and keeps the row structure, both are identities
(with no random draw) when off, and bottom-row stripes are drawn more often when weighted."""

from __future__ import annotations

import numpy as np
import torch

from inference.stixels.data import data_from_arrays
from inference.stixels.model import StixelConfig
from inference.stixels.train import TrainSettings, augment
from tests.test_stixels_data import synthetic_frames

CFG = StixelConfig(conv=((8, 3), (16, 3)), fc=(64, 32), context_cols=10)


def test_mirrored_window_is_the_mirrored_scenes_window_with_the_same_label() -> None:
    frames, labels = synthetic_frames(1, seed=2)
    f, lab = frames[0], labels[0]
    data = data_from_arrays([f, f[:, ::-1].copy()], [lab, lab[::-1]], CFG)
    s = np.arange(32)
    for top in (280, 100):
        x = data.batch(np.zeros(32, int), s, np.full(32, top))
        xm = data.batch(np.ones(32, int), 31 - s, np.full(32, top))  # the mirrored scene
        np.testing.assert_allclose(x.flip(3).numpy(), xm.numpy(), atol=1e-6)  # edges included
    np.testing.assert_array_equal(data.labels[0], data.labels[1][::-1])


def test_augment_mirrors_about_half_and_only_whole_windows() -> None:
    frames, labels = synthetic_frames(1, seed=4)
    data = data_from_arrays(frames, labels, CFG)
    x = data.batch(np.zeros(400, int), np.arange(400) % 32, np.full(400, 280))
    y = augment(x, np.random.default_rng(0), TrainSettings(mirror=True))
    same = np.array([torch.equal(a, b) for a, b in zip(x, y, strict=True)])
    flipped = np.array([torch.equal(a.flip(2), b) for a, b in zip(x, y, strict=True)])
    assert np.all(same | flipped)
    assert 0.35 < flipped.mean() < 0.65


def test_photometric_stays_in_range_and_keeps_row_structure() -> None:
    frames, labels = synthetic_frames(1, seed=6)
    data = data_from_arrays(frames, labels, CFG)
    x = data.batch(np.zeros(64, int), np.arange(64) % 32, np.full(64, 280))
    y = augment(x, np.random.default_rng(1), TrainSettings(photometric=0.3))
    assert float(y.min()) >= -0.5 and float(y.max()) <= 0.5
    assert not torch.allclose(x, y)
    # a per-sample affine map of each channel: where the input is flat (the obstacle colour)
    # the output is flat too, so an edge stays where it was
    for k in range(64):
        a, b = x[k, 0].flatten().numpy(), y[k, 0].flatten().numpy()
        inside = (b > -0.499) & (b < 0.499)
        if inside.sum() > 10 and np.ptp(a[inside]) > 0.05:
            fit = np.polyfit(a[inside], b[inside], 1)
            np.testing.assert_allclose(np.polyval(fit, a[inside]), b[inside], atol=1e-4)


def test_augment_off_is_identity_without_random_draws() -> None:
    x = torch.rand(8, 3, 100, 20) - 0.5
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    y = augment(x, rng, TrainSettings())
    assert torch.equal(x, y) and rng.bit_generator.state == before


def test_bottom_weight_draws_bottom_row_stripes_more_often() -> None:
    frames, labels = synthetic_frames(4, seed=7)
    labels = [list(r) for r in labels]
    for r in labels:
        r[3] = 479  # an obstacle covering the image's bottom row in stripe 3
    data = data_from_arrays(frames, labels, CFG)
    share = {}
    for w in (1.0, 4.0):
        ii, ss, tops = data.sample_shifted(20000, np.random.default_rng(0), bottom_weight=w)
        bottom = data.labels[ii, ss] >= 479
        assert np.all(tops[bottom] == 280)  # the one band position that holds row 479
        share[w] = bottom.mean()
    n_lab = np.isfinite(data.labels).sum()
    np.testing.assert_allclose(share[1.0], 4 / n_lab, atol=0.01)
    np.testing.assert_allclose(share[4.0], 16 / (n_lab + 12), atol=0.015)
