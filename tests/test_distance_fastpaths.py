"""The shortcuts `estimate_distances` takes for speed (`hazardnav bench distance`) give the
same numbers, bit for bit, as the plain computations they replace: one sort of a frame's
samples shared by every layer split and the scorer, the grid read's kernel reading the row
below the box, and the camera geometry with the mount's rotation made once."""

from __future__ import annotations

import numpy as np
import pytest

from inference.camera import mount_frame
from inference.depth_layers import HAVE_NUMBA, contact_samples, object_layer, score_layers
from inference.distance import (
    LAYER_SCORER_WEIGHTS,
    range_factor,
    rise_factor,
)
from tests.test_geometry_scene import INTR, MOUNT, Panel, render_depth

BACKENDS = ("numba", "numpy") if HAVE_NUMBA else ("numpy",)


def _rows(seed: int, rows: int = 80, m: int = 256) -> tuple[np.ndarray, ...]:
    """Random rows of grid samples (layers, dropouts, a few infinite returns, empty rows),
    bounds, farthest / nearest rows, layer shares, below-edge samples and crossing checks."""
    rng = np.random.default_rng(seed)
    base = rng.choice([1.0, 2.5, 4.0, 7.0], (rows, 1))
    samples = (base + rng.choice([0.0, 0.0, 1.2, 3.0], (rows, m)) + rng.normal(0, 0.03, (rows, m))).astype(np.float32)
    samples[rng.random(samples.shape) < 0.2] = np.nan
    samples[rng.random(samples.shape) < 0.01] = np.inf
    samples[:2] = np.nan
    bound = np.where(rng.random(rows) < 0.5, np.inf, rng.uniform(0.5, 9, rows))
    far = rng.random(rows) < 0.7
    frac = rng.choice([0.05, 0.1, 0.2], rows)
    below = (base + rng.choice([0.0, 1.2, 3.0, np.nan], (rows, 16))).astype(np.float32)
    check = rng.random(rows) < 0.6
    return samples, bound, far, frac, below, check


@pytest.mark.parametrize("backend", BACKENDS)
def test_layer_split_on_presorted_rows_equals_its_own_sort(backend: str) -> None:
    samples, bound, far, frac, below, check = _rows(5)
    srt = np.sort(samples, axis=1)
    for q in (0.0, 5.0, 50.0):
        own = object_layer(samples, bound, far, frac, 0.15, 0.05, q, below, check, 4.8, backend=backend)
        pre = object_layer(samples, bound, far, frac, 0.15, 0.05, q, below, check, 4.8, backend=backend,
                           sorted_samples=srt)
        ref = object_layer(samples, bound, far, frac, 0.15, 0.05, q, below, check, 4.8, backend="numpy")
        for a, b, c in zip(own, pre, ref, strict=True):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(a, c)
    assert np.isinf(own[3]).any() and np.isfinite(own[0]).any()  # rows with nothing within the bound, and not


def test_scorer_on_presorted_rows_equals_its_own_sort() -> None:
    rng = np.random.default_rng(3)
    samples, bound, _, _, below, _ = _rows(7, rows=40)
    samples[np.isinf(samples)] = np.nan  # the grid read gives no infinite range to the scorer
    depth = render_depth(INTR, MOUNT, [Panel(x=5.15, y0=-1.0, y1=1.0, top=1.5), Panel(x=8.15, y0=-6, y1=6, top=4)])
    n = len(samples)
    x1, y1 = rng.uniform(-20, 600, n), rng.uniform(-20, 440, n)
    boxes = np.column_stack([x1, y1, x1 + rng.uniform(5, 200, n), y1 + rng.uniform(5, 200, n)])
    lo = np.fmin.reduce(samples, axis=1)  # NaN for rows without a sample
    hi = lo + 0.3
    r_floor = np.where(rng.random(n) < 0.7, rng.uniform(2, 12, n), np.nan)
    flags = rng.random((n, 5)) < 0.4
    args = (samples, below, depth, range_factor(INTR, MOUNT), rise_factor(INTR, MOUNT), MOUNT.height, boxes, lo,
            hi, bound, r_floor, flags, np.asarray(LAYER_SCORER_WEIGHTS), 16, 0.15, 0.05, 0.03, 0.01)
    own = score_layers(*args, want_features=True)
    pre = score_layers(*args, want_features=True, sorted_samples=np.sort(samples, axis=1))
    for a, b in zip(own, pre, strict=True):
        np.testing.assert_array_equal(a, b)
    assert (own[2] >= 2).any()


@pytest.mark.parametrize("backend", BACKENDS)
def test_grid_read_of_one_row_is_the_below_edge_formula(backend: str) -> None:
    rng = np.random.default_rng(8)
    d = rng.uniform(0.3, 9.0, (INTR.height, INTR.width)).astype(np.float32)
    d[rng.random(d.shape) < 0.2] = np.nan
    rf, rs = range_factor(INTR, MOUNT), rise_factor(INTR, MOUNT)
    n, g = 60, 16
    us = rng.integers(0, INTR.width, (n, g))
    vs = rng.integers(INTR.height // 2, INTR.height, (n, 1))  # low rows: some floor-height samples
    _, obj, flat, _, _ = contact_samples(d, rf, rs, MOUNT.height, us, vs, 0.03, 0.01, np.full(n, np.inf),
                                         backend=backend)
    idx = vs * INTR.width + us
    r = d.ravel().take(idx) * rf.ravel().take(idx)
    z = MOUNT.height + r * rs.ravel().take(idx)
    with np.errstate(invalid="ignore"):
        want = np.where(np.abs(z) >= 0.03 + 0.01 * r, r, np.nan)
    assert obj.shape == (n, g) and obj.dtype == want.dtype
    np.testing.assert_array_equal(obj, want)
    np.testing.assert_array_equal(flat, idx)
    assert np.isnan(want[np.isfinite(r)]).any()


def test_cached_camera_geometry_equals_the_camera_module() -> None:
    rng = np.random.default_rng(2)
    rot, t = mount_frame(MOUNT)
    assert np.array_equal(rot, MOUNT.rotation_base_optical()) and np.array_equal(t, MOUNT.translation())
    p = rng.normal(0, 3, (50, 3))
    assert np.array_equal(p @ rot.T + t, MOUNT.optical_to_base(p))
    assert np.array_equal((p - t) @ rot, MOUNT.base_to_optical(p))
    assert not rot.flags.writeable  # shared between frames: nobody may change it
