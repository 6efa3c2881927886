"""Refusing unreliable readings (DistanceSettings.refuse_unreliable): a box whose depth holds
several layers metres apart, none of which the scorer can tell for the object, gets no
distance and says why; a clear box keeps its reading; the predictor's fit (`fit_refusal`)
recovers a known log-linear mean; the fit command prints the fit of its stores."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from inference.distance import (
    METHOD_DEPTH,
    METHOD_NONE,
    ZONE_UNKNOWN,
    DistanceError,
    DistanceSettings,
    estimate_distances,
    range_factor,
)
from inference.distance_refusal import REFUSAL_FEATURES, REFUSAL_WEIGHTS, predicted_sq_error
from tests.test_geometry_scene import INTR, MOUNT, Panel, panel_box, render_depth

ON = DistanceSettings(refuse_unreliable=True)


def _striped_box(ranges: tuple[float, ...] = (2.0, 4.0, 6.0, 8.0)) -> tuple[np.ndarray, np.ndarray]:
    """A box above the horizon (no floor contact to bound it) whose depth is vertical stripes
    at the given ranges, equal in size, none continuing past the box (no return around it):
    nothing tells which of these layers metres apart is the object."""
    box = np.array([200.0, 60.0, 440.0, 140.0])
    x1, y1, x2, y2 = box.astype(int)
    rf = range_factor(INTR, MOUNT)
    d = np.full((INTR.height, INTR.width), np.nan, np.float32)
    edges = np.linspace(x1, x2, len(ranges) + 1).astype(int)
    for r, a, b in zip(ranges, edges[:-1], edges[1:], strict=True):
        d[y1:y2, a:b] = r / rf[y1:y2, a:b]
    return d, box


def _wall(y0: float = -0.8, y1: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """A wall 4 m away filling its box, the floor below: one layer, nothing to doubt."""
    wall = Panel(x=4.15, y0=y0, y1=y1, top=2.0)
    return render_depth(INTR, MOUNT, [wall]), panel_box(INTR, MOUNT, wall)


def test_an_ambiguous_box_is_refused_with_the_reason_and_a_clear_box_is_not() -> None:
    d, box = _striped_box()
    off = estimate_distances(box[None], ["staircase"], d, INTR, MOUNT)
    assert off.method[0] == METHOD_DEPTH  # without refusal it reads one of the stripes
    got = estimate_distances(box[None], ["staircase"], d, INTR, MOUNT, ON)
    assert got.predicted_sq_m2[0] > ON.refuse_sq_m2
    assert got.method[0] == METHOD_NONE and got.zone[0] == ZONE_UNKNOWN
    assert got.reason[0].startswith("ambiguous layers: predicted squared position error")
    assert "among 4 candidate layers" in got.reason[0]
    assert np.isnan(got.distance_m[0]) and np.isnan(got.point_base[0]).all()
    assert got.row(0)["distance_m"] is None and got.row(0)["distance_reason"] == got.reason[0]

    d, box = _wall()
    clear = estimate_distances(box[None], ["elevator"], d, INTR, MOUNT, ON)
    assert clear.method[0] == METHOD_DEPTH and clear.reason[0] == ""
    assert clear.predicted_sq_m2[0] < 0.5 * ON.refuse_sq_m2
    assert clear.distance_m[0] == pytest.approx(4.0, abs=0.05)


def test_the_threshold_decides_and_the_predictor_alone_changes_nothing() -> None:
    d, box = _striped_box()
    w_d, w_box = _wall(1.5, 2.5)  # to the left of the stripes
    assert w_box[2] < box[0]
    depth = np.where(np.isfinite(d), d, w_d)  # both boxes in one frame
    boxes = np.stack([box, w_box])
    classes = ["staircase", "elevator"]
    off = estimate_distances(boxes, classes, depth, INTR, MOUNT)
    lax = estimate_distances(boxes, classes, depth, INTR, MOUNT, replace(ON, refuse_sq_m2=1e6))
    for name in ("distance_m", "clearance_m", "point_base", "bearing"):
        np.testing.assert_array_equal(getattr(off, name), getattr(lax, name))
    assert list(off.method) == list(lax.method) and list(off.reason) == list(lax.reason)
    assert off.predicted_sq_m2 is None  # off by default: not even computed
    # the kept features are the predictor's inputs, its prediction their log-linear mean
    kept = estimate_distances(boxes, classes, depth, INTR, MOUNT, DistanceSettings(keep_layer_features=True))
    assert kept.refusal_features.shape == (2, len(REFUSAL_FEATURES))
    np.testing.assert_allclose(kept.predicted_sq_m2, predicted_sq_error(kept.refusal_features, REFUSAL_WEIGHTS))
    np.testing.assert_allclose(kept.predicted_sq_m2, lax.predicted_sq_m2)
    multi = kept.refusal_features[:, REFUSAL_FEATURES.index("multi")]
    assert list(multi) == [1.0, 0.0]  # the stripes are candidates to weigh, the wall is one layer
    assert kept.refusal_features[0, REFUSAL_FEATURES.index("spread")] > 0.2  # layers metres apart
    # a threshold between the two predictions refuses exactly the ambiguous box
    mid = float(np.sqrt(kept.predicted_sq_m2[0] * kept.predicted_sq_m2[1]))
    cut = estimate_distances(boxes, classes, depth, INTR, MOUNT, replace(ON, refuse_sq_m2=mid))
    assert list(cut.method) == [METHOD_NONE, METHOD_DEPTH]


def test_a_box_without_a_reading_has_no_prediction() -> None:
    d = np.full((INTR.height, INTR.width), np.nan, np.float32)  # no return anywhere
    got = estimate_distances(np.array([[100.0, 300.0, 200.0, 400.0]]), ["furniture"], d, INTR, MOUNT, ON)
    assert got.method[0] == METHOD_NONE and not got.reason[0].startswith("ambiguous")
    assert np.isnan(got.predicted_sq_m2[0])


def test_refusal_settings_are_checked() -> None:
    with pytest.raises(DistanceError, match="refusal_weights"):
        DistanceSettings(refusal_weights=(1.0, 2.0))
    with pytest.raises(DistanceError, match="refuse_unreliable needs"):
        DistanceSettings(refuse_unreliable=True, layer_weights=None)
    with pytest.raises(DistanceError, match="refuse_unreliable needs"):
        DistanceSettings(refuse_unreliable=True, statistic="median")
    with pytest.raises(DistanceError, match="refuse_sq_m2"):
        DistanceSettings(refuse_sq_m2=0.0)


def test_fit_refusal_recovers_a_log_linear_mean() -> None:
    """Squared errors drawn with mean exp(x . w) (exponentially: heavy-tailed, as real
    misses are): the fit finds w in the features' own units, deterministically."""
    from app.experiments.distance_fit import fit_refusal

    rng = np.random.default_rng(1)
    n, f = 20000, 4
    x = np.column_stack([np.ones(n), rng.normal(3.0, 2.0, n), rng.random(n) < 0.3, rng.uniform(0, 5, (n, f - 3))])
    w = np.array([-2.0, 0.4, 1.5, -0.3])
    y = rng.exponential(np.exp(x @ w))
    got = fit_refusal([(x[: n // 2], y[: n // 2]), (x[n // 2:], y[n // 2:])], lam=1e-6)
    np.testing.assert_allclose(got, w, atol=0.06)
    assert np.array_equal(got, fit_refusal([(x[: n // 2], y[: n // 2]), (x[n // 2:], y[n // 2:])], lam=1e-6))


def test_refusal_figures_count_what_was_refused() -> None:
    from app.experiments.distance_fit import refusal_figures

    x = np.array([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0], [1.0, 3.0]])
    w = np.array([-1.0, 0.5])  # predicted exp(-1), exp(-0.5), 1, exp(0.5): only the last above 1
    fig = refusal_figures(w, (x, np.array([0.1, 2.0, 0.2, 3.0])))
    assert fig == {"readings": 4, "kept": 3, "refused": 1, "refused_gross": 1, "precision": 1.0, "gross": 2,
                   "gross_left": 1, "mse_m2": pytest.approx(1.325), "mse_kept_m2": pytest.approx(2.3 / 3)}


def test_distance_refusal_fit_command_prints_the_fit_of_its_stores(tmp_path, capsys) -> None:
    """`hazardnav experiment distance-refusal-fit STORE --held-out OTHER` prints the weights
    `fit_refusal` gives on STORE's frames, ready to paste, and what refusing with them does on
    each store."""
    from app.cli.main import main
    from app.experiments.distance_fit import fit_refusal, refusal_figures, refusal_training_data
    from labeling.store import Store
    from maps.sim.dataset import generate_dataset

    paths, data = [tmp_path / "fit.db", tmp_path / "held.db"], []
    for p, seed in zip(paths, (5, 6), strict=True):
        s = Store.open(p)
        try:
            generate_dataset(s, 5, seed=seed)
            data.append(refusal_training_data(s))
        finally:
            s.close()
    assert len(data[0][1]) > 0 and data[0][0].shape[1] == len(REFUSAL_FEATURES)
    assert np.all(data[0][1] >= 0)
    assert main(["experiment", "distance-refusal-fit", str(paths[0]), "--held-out", str(paths[1])]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    got = json.loads(out[-1])
    want = fit_refusal([data[0]])
    assert got["weights"] == [round(float(v), 4) for v in want]
    assert out[-2] == "REFUSAL_WEIGHTS: tuple[float, ...] = (" + ", ".join(f"{v:.4f}" for v in want) + ")"
    assert got["fitted"] == [{"store": str(paths[0]), **refusal_figures(want, data[0])}]
    assert got["held_out"] == [{"store": str(paths[1]), **refusal_figures(want, data[1])}]
    assert main(["experiment", "distance-refusal-fit", str(tmp_path / "none.db")]) != 0


def test_experiment_distance_can_refuse_unreliable_readings(store, capsys) -> None:
    """`hazardnav experiment distance --refuse-unreliable` scores the same boxes; exactly the
    readings the predictor expects worse than 1 m^2 move to "no distance", under its reason."""
    from app.cli.main import main
    from app.experiments.distance_fit import refusal_training_data
    from maps.sim.dataset import generate_dataset

    generate_dataset(store, 6, seed=3)
    x, _y = refusal_training_data(store)
    n_refused = int((predicted_sq_error(x, REFUSAL_WEIGHTS) > DistanceSettings().refuse_sq_m2).sum())
    assert n_refused >= 1  # this frame set holds a reading to refuse
    path = store.path
    store.close()
    figs = []
    for extra in ([], ["--refuse-unreliable"]):
        assert main(["--db", str(path), "experiment", "distance", "--no-oracle", *extra]) == 0
        figs.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    off, on = figs
    assert on["boxes"] == off["boxes"] and on["settings"]["refuse_unreliable"] is True
    assert on["no_distance"] == off["no_distance"] + n_refused
    refused = {k: v["n"] for k, v in on["no_distance_reasons"].items()
               if k in ("ambiguous layers", "unreliable reading")}
    assert sum(refused.values()) == n_refused
    assert not any(k in off["no_distance_reasons"] for k in refused)
