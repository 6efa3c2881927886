"""The distance experiment's scoring (app.experiments.distance.summarise) on hand-made
records: what the headline MSE counts, and that boxes without a distance are counted beside
it rather than dropped silently."""

from __future__ import annotations

import pytest

from app.experiments.distance import range_bin, summarise


def _rec(cls: str, true_m: float, est_m: float | None, sq: float | None, method: str = "depth") -> dict:
    return {"image": 1, "id": 1, "class": cls, "level": "low", "method": method, "true_m": true_m,
            "est_m": est_m, "err_m": None if est_m is None else est_m - true_m, "sq_m2": sq,
            "reason": None if sq is not None else "the box's floor contact is beyond the reach: x", "box": [0, 0, 1, 1]}


def test_summary_counts_no_distance_beside_the_mse() -> None:
    recs = [_rec("person", 1.0, 1.1, 0.01), _rec("person", 3.0, 2.0, 1.0),
            _rec("elevator", 12.0, None, None, "none"), _rec("elevator", 5.0, 5.0, 0.0)]
    figures, groups, worst = summarise(recs, skipped=2, mismatched=0, settings={"statistic": "contact"})
    assert figures["boxes"] == 4 and figures["no_distance"] == 1 and figures["skipped"] == 2
    assert figures["position_mse_m2"] == pytest.approx((0.01 + 1.0 + 0.0) / 3)
    assert figures["per_class"]["elevator"]["no_distance"] == 1
    assert figures["per_range"]["range 10+ m"] == groups["range 10+ m"]
    assert figures["per_range"]["range <10 m (reach)"]["n"] == 3
    assert figures["within_25cm"] == pytest.approx(2 / 3)
    assert figures["within_0_1m2"] == pytest.approx(2 / 3)  # Macias-Garcia et al.'s (StixelNet) rule: 0.01 and 0.0 count, 1.0 does not
    assert figures["per_class"]["person"]["within_0_1m2"] == 0.5
    assert figures["per_class"]["elevator"]["within_0_1m2"] == 1.0  # over the boxes with a distance
    assert [r["true_m"] for r in figures["worst_within_reach"]] == [3.0, 1.0, 5.0]
    assert worst[0]["sq_m2"] == 1.0
    assert figures["no_distance_reasons"] == {"the box's floor contact is beyond the reach": {"n": 1, "within_reach": 0}}


def test_range_bins_end_at_the_depth_reach() -> None:
    assert [range_bin(d) for d in (0.5, 2.0, 5.9, 9.99, 10.0, 30.0)] == [
        "range 0-2 m", "range 2-4 m", "range 4-6 m", "range 6-10 m", "range 10+ m", "range 10+ m"]
