"""Safe distance through depth noise: the chosen layer's near part is read after averaging
each sample with its same-layer grid neighbours (`layer_near_part`); and the compiled (numba)
layer choice and smoothing equal their numpy versions."""

from __future__ import annotations

import numpy as np
import pytest

from inference.depth_layers import HAVE_NUMBA, layer_near_part, object_layer
from inference.distance import METHOD_DEPTH, DistanceSettings, estimate_distances
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth


def _noisy_wall(x: float, seed: int) -> np.ndarray:
    """An upright wall at base x with the simulated sensor's noise (sigma = 0.0025 z^2)."""
    d = render_depth(INTR, MOUNT, [Panel(x=x, y0=-0.8, y1=0.8, top=2.0)])
    rng = np.random.default_rng(seed)
    return (d + 0.0025 * d**2 * rng.standard_normal(d.shape)).astype(np.float32)


def test_smoothed_near_part_is_closer_to_the_surface_than_a_raw_low_percentile() -> None:
    # at 8 m sigma is 0.16 m: a raw 5th percentile sits ~0.26 m in front of the wall
    wall = Panel(x=8.15, y0=-0.8, y1=0.8, top=2.0)
    box = panel_box(INTR, MOUNT, wall)
    smooth, raw = [], []
    for seed in range(8):
        d = _noisy_wall(8.15, seed)
        smooth.append(estimate_distances(box[None], ["elevator"], d, INTR, MOUNT).distance_m[0])
        raw.append(estimate_distances(box[None], ["elevator"], d, INTR, MOUNT,
                                      DistanceSettings(smooth_q=None)).distance_m[0])
    smooth, raw = np.array(smooth) - 8.0, np.array(raw) - 8.0
    assert np.sqrt(np.mean(smooth**2)) < 0.6 * np.sqrt(np.mean(raw**2))
    assert np.all(np.abs(smooth) < 0.2)


def test_smoothing_keeps_an_exact_surface_and_its_edge() -> None:
    # noise-free: the near part of a wall is still the wall (averaging one surface's samples
    # with same-layer neighbours cannot move it), and a nearer second panel in the same box
    # is not averaged into it
    wall = Panel(x=3.15, y0=-0.8, y1=0.8, top=2.0)
    box = panel_box(INTR, MOUNT, wall)
    d = render_depth(INTR, MOUNT, [wall])
    r = estimate_distances(box[None], ["elevator"], d, INTR, MOUNT)
    assert r.method[0] == METHOD_DEPTH and r.distance_m[0] == pytest.approx(3.0, abs=0.01)
    post = Panel(x=2.15, y0=-0.2, y1=0.1, top=2.5)  # in front of part of the wall
    d = render_depth(INTR, MOUNT, [wall, post])
    r = estimate_distances(box[None], ["furniture"], d, INTR, MOUNT)
    assert r.method[0] == METHOD_DEPTH and r.distance_m[0] == pytest.approx(3.0, abs=0.01)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_numba_and_numpy_near_part_agree() -> None:
    rng = np.random.default_rng(3)
    g = 16
    samples = rng.uniform(1.0, 9.0, (60, g * g)).astype(np.float32)
    samples[rng.random(samples.shape) < 0.3] = np.nan
    lo = rng.uniform(1.0, 4.0, 60).astype(np.float32)
    hi = (lo + rng.uniform(0.0, 4.0, 60)).astype(np.float32)
    hi[:3] = lo[:3] - 1  # rows without a layer
    for q in (0.0, 2.0, 5.0, 50.0):
        v_nb, c_nb = layer_near_part(samples, lo, hi, g, q, backend="numba")
        v_np, c_np = layer_near_part(samples, lo, hi, g, q, backend="numpy")
        assert np.all(np.isnan(v_nb[:3])) and np.all(np.isnan(v_np[:3]))
        np.testing.assert_allclose(v_nb, v_np, rtol=1e-5)
        assert np.array_equal(c_nb[3:], c_np[3:])
        # the column returned is a layer member
        rows = np.arange(3, 60)
        picked = samples[rows, c_nb[3:]]
        assert np.all((picked >= lo[3:]) & (picked <= hi[3:]))


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_numba_and_numpy_layer_choice_agree() -> None:
    # random rows of grid samples with dropouts, bounds, farthest / nearest rows, the
    # crossing test's below-edge samples: every output equal
    rng = np.random.default_rng(5)
    rows, m = 80, 256
    base = rng.choice([1.0, 2.5, 4.0, 7.0], (rows, 1))
    samples = (base + rng.choice([0.0, 0.0, 1.2, 3.0], (rows, m)) + rng.normal(0, 0.03, (rows, m))).astype(np.float32)
    samples[rng.random(samples.shape) < 0.2] = np.nan
    samples[:2] = np.nan  # rows without any sample
    bound = np.where(rng.random(rows) < 0.5, np.inf, rng.uniform(2, 9, rows))
    far = rng.random(rows) < 0.7
    frac = rng.choice([0.05, 0.1, 0.2], rows)
    below = (base + rng.choice([0.0, 1.2, 3.0, np.nan], (rows, 16))).astype(np.float32)
    check = rng.random(rows) < 0.6
    for q in (0.0, 5.0, 50.0):
        nb = object_layer(samples, bound, far, frac, 0.15, 0.05, q, below, check, 4.8, backend="numba")
        py = object_layer(samples, bound, far, frac, 0.15, 0.05, q, below, check, 4.8, backend="numpy")
        np.testing.assert_array_equal(nb[0], py[0])  # value (NaN where none / hidden)
        for a, b in zip(nb[1:], py[1:], strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert py[5].any() and not py[5].all()  # some rows saw only a crossing layer
