"""Safe distance through depth noise: the chosen layer's near part is read after averaging
each sample with its same-layer grid neighbours (`layer_near_part`), then re-read on every
pixel around that sample (`refine_near_part`); and the compiled (numba) grid read, layer
choice, smoothing and re-read equal their numpy versions."""

from __future__ import annotations

import numpy as np
import pytest

from inference.depth_layers import (
    HAVE_NUMBA,
    contact_samples,
    layer_near_part,
    object_layer,
    refine_near_part,
    window_stats,
)
from inference.distance import (
    METHOD_DEPTH,
    DistanceSettings,
    estimate_distances,
    range_factor,
    rise_factor,
)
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
    smooth, raw, dense = [], [], []
    for seed in range(8):
        d = _noisy_wall(8.15, seed)
        # (the grid's readers alone: the dense re-read after them is off)
        smooth.append(estimate_distances(box[None], ["elevator"], d, INTR, MOUNT,
                                         DistanceSettings(refine_cells=0)).distance_m[0])
        raw.append(estimate_distances(box[None], ["elevator"], d, INTR, MOUNT,
                                      DistanceSettings(smooth_q=None, refine_cells=0)).distance_m[0])
        dense.append(estimate_distances(box[None], ["elevator"], d, INTR, MOUNT).distance_m[0])
    smooth, raw, dense = np.array(smooth) - 8.0, np.array(raw) - 8.0, np.array(dense) - 8.0
    assert np.sqrt(np.mean(smooth**2)) < 0.6 * np.sqrt(np.mean(raw**2))
    assert np.all(np.abs(smooth) < 0.2)
    # the default (dense 5 x 5 re-read around the smoothed pick) is no worse than the grid's
    assert np.sqrt(np.mean(dense**2)) <= np.sqrt(np.mean(smooth**2)) + 0.01
    assert np.all(np.abs(dense) < 0.2)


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


def _ridge(u0: float, r0: float, slope: float) -> tuple[np.ndarray, np.ndarray]:
    """A vertical ridge (a pillar's edge facing the camera) in the upper image: horizontal
    range r0 at column u0, growing by `slope` metres per pixel to either side; noise-free.
    Returns the depth image (optical metres, NaN elsewhere) and its box."""
    box = np.array([150.0, 10.0, 470.0, 110.0])  # above the horizon: no floor in it
    v, u = np.mgrid[0:INTR.height, 0:INTR.width]
    r = r0 + slope * np.abs(u - u0)
    inside = (u >= box[0]) & (u < box[2]) & (v >= box[1]) & (v < box[3])
    d = np.where(inside, r / range_factor(INTR, MOUNT), np.nan).astype(np.float32)
    return d, box


def test_dense_reread_finds_the_nearest_pixel_between_grid_samples() -> None:
    # a 320 px box: the grid samples every 20 px, so a ridge between two sample columns is
    # missed by up to 10 px (0.05 m of range here) and its 3 x 3 smoothing spans 40 px;
    # the re-read on every pixel of the sample's cell finds the ridge itself
    errs_on, errs_off, lateral = [], [], []
    for u0 in (233.0, 241.0, 327.0, 404.0):
        d, box = _ridge(u0, 4.0, 0.005)
        on = estimate_distances(box[None], ["furniture"], d, INTR, MOUNT)
        off = estimate_distances(box[None], ["furniture"], d, INTR, MOUNT, DistanceSettings(refine_cells=0))
        assert on.method[0] == METHOD_DEPTH and off.method[0] == METHOD_DEPTH
        errs_on.append(abs(on.range_m[0] - 4.0))
        errs_off.append(abs(off.range_m[0] - 4.0))
        u_on = INTR.fx * on.point_optical[0, 0] / on.point_optical[0, 2] + INTR.cx
        lateral.append(abs(u_on - u0))
    # the 5 x 5 mean of a V is 0.012 m above its apex; the grid's reading is several times that
    assert max(errs_on) < 0.015
    assert np.mean(errs_off) > 2 * np.mean(errs_on)
    assert max(lateral) <= 1.0  # the point is placed on the ridge's own pixel column


def test_dense_reread_through_noise_is_no_worse_than_the_grid() -> None:
    # the simulated sensor's noise (sigma = k z^2) on the ridge at 7 m: the dense 5 x 5 mean
    # is not pulled in front of the surface by the noise more than the grid's reader is
    rng = np.random.default_rng(11)
    on, off = [], []
    for seed in range(6):
        d, box = _ridge(300.0 + 3 * seed, 7.0, 0.005)
        d = (d + 0.0025 * d**2 * rng.standard_normal(d.shape)).astype(np.float32)
        on.append(estimate_distances(box[None], ["furniture"], d, INTR, MOUNT).range_m[0] - 7.0)
        off.append(estimate_distances(box[None], ["furniture"], d, INTR, MOUNT,
                                      DistanceSettings(refine_cells=0)).range_m[0] - 7.0)
    assert np.sqrt(np.mean(np.square(on))) <= np.sqrt(np.mean(np.square(off))) + 0.01
    assert np.all(np.abs(on) < 0.25)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_numba_and_numpy_grid_read_and_reread_agree() -> None:
    rng = np.random.default_rng(8)
    d = rng.uniform(0.5, 9.0, (INTR.height, INTR.width)).astype(np.float32)
    d[rng.random(d.shape) < 0.2] = np.nan
    rf, rs = range_factor(INTR, MOUNT), rise_factor(INTR, MOUNT)
    n, g = 50, 16
    x1, y1 = rng.uniform(0, 600, n), rng.uniform(0, 440, n)
    x2, y2 = np.minimum(x1 + rng.uniform(5, 300, n), 640), np.minimum(y1 + rng.uniform(5, 300, n), 480)
    t = (np.arange(g) + 0.5) / g
    us = np.clip((x1[:, None] + (x2 - x1)[:, None] * t).astype(np.intp), 0, INTR.width - 1)
    vs = np.clip((y1[:, None] + (y2 - y1)[:, None] * t).astype(np.intp), 0, INTR.height - 1)
    bound = np.where(rng.random(n) < 0.5, np.inf, rng.uniform(1, 9, n))
    nb = contact_samples(d, rf, rs, MOUNT.height, us, vs, 0.03, 0.01, bound, backend="numba")
    py = contact_samples(d, rf, rs, MOUNT.height, us, vs, 0.03, 0.01, bound, backend="numpy")
    for a, b in zip(nb, py, strict=True):
        np.testing.assert_array_equal(a, b)
    assert 0 < int(np.isnan(nb[1]).sum() - np.isnan(nb[0]).sum())  # some floor-height samples
    boxes = np.column_stack([np.floor(x1), np.floor(y1), np.ceil(x2), np.ceil(y2)]).astype(np.int64)
    pix = nb[2][np.arange(n), rng.integers(0, g * g, n)]
    lo = rng.uniform(0.5, 5.0, n)
    hi = lo + rng.uniform(0.0, 3.0, n)
    rows = rng.random(n) < 0.8
    ru, rv = rng.integers(0, 8, n), rng.integers(0, 8, n)
    for half in (0, 1, 2):
        a = refine_near_part(d, rf, rs, MOUNT.height, pix, lo, hi, rows, boxes, ru, rv, half,
                             0.15, 0.05, 0.03, 0.01, backend="numba")
        b = refine_near_part(d, rf, rs, MOUNT.height, pix, lo, hi, rows, boxes, ru, rv, half,
                             0.15, 0.05, 0.03, 0.01, backend="numpy")
        np.testing.assert_allclose(a[0], b[0], rtol=1e-9)
        assert np.array_equal(a[1], b[1])
        got = np.isfinite(a[0])
        assert got.any() and not got[~rows].any() and np.array_equal(a[1][~rows], pix[~rows])
        # the pixel returned is a layer member inside its box
        r = d.ravel()[a[1][got]] * rf.ravel()[a[1][got]]
        assert np.all((r >= lo[got] - 0.15 - 0.05 * lo[got]) & (r <= hi[got] + 0.15 + 0.05 * hi[got]))


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_numba_and_numpy_window_stats_agree() -> None:
    rng = np.random.default_rng(2)
    samples = rng.uniform(0.5, 9.0, (40, 256)).astype(np.float32)
    samples[rng.random(samples.shape) < 0.3] = np.nan
    rows = np.array([0, 3, 7, 39, 12])
    lo = rng.uniform(1.0, 5.0, len(rows))
    hi = lo + np.array([0.5, 1.0, 0.0, -1.0, 3.0])  # one empty window
    a = window_stats(samples, rows, lo, hi, backend="numba")
    b = window_stats(samples, rows, lo, hi, backend="numpy")
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[0][3] == 0 and a[2][3] == np.inf and a[0][0] > 0
    assert np.all(samples[rows[a[0] > 0], a[1][a[0] > 0]] == a[2][a[0] > 0].astype(np.float32))
