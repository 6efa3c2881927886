"""Seed 002's stixel metrics on hand-made cases."""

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
