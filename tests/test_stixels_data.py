"""Stixel data: training crops equal inference crops, and band-shift augmentation keeps every
target inside its shifted band. Also home of the tiny synthetic frames other stixel tests use."""

from __future__ import annotations

import numpy as np
import pytest

from inference.stixels.data import data_from_arrays, load_stixel_data
from inference.stixels.model import StixelConfig, StixelError, frame_to_stripes


def synthetic_frames(n: int, seed: int = 0, free_fraction: float = 0.1):
    """Frames whose stripes show a flat-coloured obstacle above its foot row y and a light,
    noisy floor below; y per stripe (None = free), piecewise constant over a few stripes."""
    rng = np.random.default_rng(seed)
    frames, labels = [], []
    for _ in range(n):
        f = np.clip(rng.normal(170, 12, (480, 640, 3)), 0, 255).astype(np.uint8)
        rows: list[int | None] = []
        s = 0
        while s < 32:
            run = int(rng.integers(2, 7))
            y = None if rng.random() < free_fraction else int(rng.integers(200, 476))
            colour = rng.integers(10, 90, 3)
            for k in range(s, min(32, s + run)):
                if y is not None:
                    f[:y, k * 20 : (k + 1) * 20] = colour
                rows.append(y)
            s += run
        frames.append(f)
        labels.append(rows)
    return frames, labels


def test_training_crop_equals_inference_crop_for_any_band() -> None:
    cfg = StixelConfig()
    frames, labels = synthetic_frames(2)
    data = data_from_arrays(frames, labels, cfg)
    for top in (280, 0, 130, 176):
        x = data.batch(np.array([1] * 32), np.arange(32), np.full(32, top))
        ref = frame_to_stripes(frames[1], cfg, h_min=top)
        np.testing.assert_allclose(x.numpy(), ref.numpy(), atol=1e-6)


def test_band_shift_keeps_targets_in_band_and_varies_height() -> None:
    cfg = StixelConfig()
    frames, labels = synthetic_frames(3, seed=1)
    data = data_from_arrays(frames, labels, cfg)
    rng = np.random.default_rng(0)
    ii, ss, tops = data.sample_shifted(2000, rng)
    y = data.targets(ii, ss, tops).numpy()
    assert np.all(np.isfinite(y)) and np.all((y >= 280) & (y < 480))
    assert np.all(tops % 2 == 0) and np.all((tops >= 0) & (tops <= 280))
    # the same labelled stripe appears at many band heights
    one = (ii == ii[0]) & (ss == ss[0])
    assert len(np.unique(tops[one])) > 3
    # target = label - top + h_min
    np.testing.assert_allclose(y, data.labels[ii, ss] - tops + 280)


def test_store_labels_round_trip(store) -> None:
    cfg = StixelConfig()
    frames, labels = synthetic_frames(2, seed=2)
    ids = [store.images.add(f, split="train", source="synthetic") for f in frames]
    store.stixels.replace(ids[0], labels[0], stripe_width=20)
    data = load_stixel_data(store, ids, cfg)
    assert data.image_ids == [ids[0]]  # the second image has no labels
    want = np.array([np.nan if r is None else r for r in labels[0]], float)
    np.testing.assert_array_equal(data.labels[0], want)
    store.stixels.replace(ids[1], [300] * 40, stripe_width=16)
    with pytest.raises(StixelError, match="16-px stripes"):
        load_stixel_data(store, ids, cfg)


def test_free_samples_hold_no_obstacle_foot() -> None:
    from inference.stixels.data import sample_free

    cfg = StixelConfig()
    frames, labels = synthetic_frames(3, seed=4, free_fraction=0.3)
    data = data_from_arrays(frames, labels, cfg)
    ii, ss, tops = sample_free(data, 1000, np.random.default_rng(1))
    y = data.labels[ii, ss]
    assert len(ii) > 100 and np.all(tops % 2 == 0) and np.all((tops >= 0) & (tops <= 280))
    assert np.all(~np.isfinite(y) | (y < tops))  # free stripe, or the foot is above the band
    assert np.isnan(data.targets(ii, ss, tops).numpy()).all()
