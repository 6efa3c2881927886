"""Macias-Garcia et al.'s stixel metrics on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from inference.stixels.evaluate import evaluate_rows
from inference.stixels.model import StixelConfig

CFG = StixelConfig()


def test_within_tolerance_and_mse_by_hand() -> None:
    label = np.array([300.0, 300.0, 400.0, 400.0, 470.0])
    pred = np.array([304.0, 295.0, 400.0, np.nan, 460.0])  # +4 ok, -5 miss, exact, free, -10
    m = evaluate_rows(pred, label, CFG)
    assert m["n"] == 5
    assert m["within"] == pytest.approx(2 / 5)
    assert m["mse_px2"] == pytest.approx((16 + 25 + 0 + 100) / 4)
    assert m["missed"] == pytest.approx(1 / 5)
    z = {d["zone"]: d for d in m["zones"]}
    assert z[5]["n"] == 2 and z[5]["within"] == 0.5 and z[5]["mse_px2"] == pytest.approx(20.5)
    assert z[30]["n"] == 2 and z[30]["within"] == 0.5 and z[30]["mse_px2"] == 0.0
    assert z[47]["n"] == 1 and z[47]["within"] == 0.0
    assert z[0]["n"] == 0 and z[0]["within"] is None


def test_labels_outside_band_are_not_counted() -> None:
    m = evaluate_rows(np.array([250.0, 300.0, np.nan]), np.array([250.0, 301.0, np.nan]), CFG)
    assert m["n"] == 1 and m["within"] == 1.0 and m["mse_px2"] == 1.0


def _onehot(rows_bins: list[tuple[int, float]]) -> np.ndarray:
    """One frame of stripes: best bin b with probability q, the rest spread evenly."""
    p = np.zeros((1, len(rows_bins), 50))
    for j, (b, q) in enumerate(rows_bins):
        p[0, j] = (1 - q) / 49
        p[0, j, b] = q
    return p


def test_correct_weighs_obstacle_and_empty_stripes() -> None:
    from inference.stixels.evaluate import metrics_from_rows

    label = np.array([[300.0, 400.0, 250.0, np.nan]])  # two in band, foot above band, free
    pred = np.array([[301.0, np.nan, 330.0, np.nan]])  # hit, missed, false alarm, right "free"
    m = metrics_from_rows(pred, label, CFG)
    assert m["within"] == 0.5 and m["false_alarm"] == 0.5 and m["n_empty"] == 2
    assert m["correct"] == pytest.approx(2 / 4)


def test_threshold_sweep_picks_the_best_on_the_given_split() -> None:
    from inference.stixels.evaluate import sweep_thresholds

    # obstacles predicted right with confidence 0.5 and 0.7; empty stripes with 0.25 and 0.35
    probs = _onehot([(5, 0.5), (30, 0.7), (10, 0.25), (12, 0.35)])
    label = np.array([[300.0, 400.0, 250.0, np.nan]])
    thr, sweep = sweep_thresholds(probs, label, CFG, candidates=[0.2, 0.3, 0.4, 0.6])
    by = {r["threshold"]: r for r in sweep}
    assert by[0.2]["correct"] == 0.5 and by[0.3]["correct"] == 0.75 and by[0.4]["correct"] == 1.0
    assert by[0.6]["correct"] == 0.75 and thr == 0.4
    # ties go to the higher threshold
    thr, _ = sweep_thresholds(probs, label, CFG, candidates=[0.36, 0.45])
    assert thr == 0.45
