"""Fitting the distance estimator's two learned parts on the stored synthetic frames: the
layer scorer (inference.distance.LAYER_SCORER_WEIGHTS, `hazardnav experiment distance-fit`)
and the refusal predictor (inference.distance_refusal.REFUSAL_WEIGHTS, `hazardnav experiment
distance-refusal-fit`). Both are fitted to what the whole estimator's reading really costs
against the simulated scene, so they read the experiment's frames and truth; they are apart
from it because only a refit needs them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from app.experiments.distance import scored_frames
from app.experiments.distance_truth import object_truth
from inference.distance import DistanceSettings

# The learned layer choice's fit (inference.distance.LAYER_SCORER_WEIGHTS): each candidate
# layer of each box is scored by what choosing it really costs, i.e. the squared map-position
# error of the whole estimator with that layer forced (its later rules included), and a
# linear softmax over a box's candidates is fitted to minimise the expected cost.
SCORER_LAMBDA = 1.0  # L2 penalty (leave-one-seed-out: 0.3 did worse over six seeds, 3 over ten)
SCORER_NONE_COST = 1.0  # m^2: the cost given to a forced choice that ends with no distance
SCORER_START_CHOSEN = 5.0  # the fit starts from "keep the rules' layer"


def scorer_training_data(store: Any, progress: Callable[[float, str], None] | None = None,
                         settings: DistanceSettings | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per box where the scorer chooses (two or more candidate layers, a depth reading, a
    ground truth) of the store's synthetic frames: its candidates' features (B, K, F), which
    candidates exist (B, K) and each one's cost (B, K): the squared map-position error of
    `estimate_distances` forced to take it (`force_layer`), SCORER_NONE_COST where that gives
    no distance. The rules' layer costs what the rules give (forcing it changes nothing)."""
    from dataclasses import replace

    from inference.distance import estimate_distances, range_factor

    base = replace(settings or DistanceSettings(), keep_layer_features=True, force_layer=None)
    k_max = base.layer_candidates
    feats, valid, costs = [], [], []
    for sf in scored_frames(store, progress):
        if sf.frame is None:
            continue
        _iid, objs, frame, world, intr, mount, pose, depth, boxes = sf
        assert depth is not None and boxes is not None  # (every reproduced frame has both)
        classes = [o["class"] for o in objs]
        rfac = range_factor(intr, mount)
        gts = [object_truth(frame, world, int(o["id"]), pose, rfac) for o in objs]
        res = estimate_distances(boxes, classes, depth, intr, mount, base)
        count, layer_feats = res.layer_count, res.layer_features
        assert count is not None and layer_feats is not None  # (keep_layer_features)
        rows = [j for j in range(len(objs)) if count[j] >= 2 and gts[j] is not None]
        if not rows:
            continue
        cost = np.zeros((len(objs), k_max))
        for k in range(k_max):
            forced = estimate_distances(boxes, classes, depth, intr, mount, replace(base, force_layer=k))
            xy = pose.base_to_map(forced.point_base)[:, :2]
            for j in rows:
                gt = gts[j]
                if k < count[j] and gt is not None:
                    ok = forced.method[j] != "none"
                    cost[j, k] = float(np.sum((xy[j] - gt[0]) ** 2)) if ok else SCORER_NONE_COST
        for j in rows:
            feats.append(layer_feats[j])
            valid.append(np.arange(k_max) < count[j])
            costs.append(cost[j])
    n_f = len(base.layer_weights or ()) or 1
    if not feats:
        return np.zeros((0, k_max, n_f)), np.zeros((0, k_max), bool), np.zeros((0, k_max))
    return np.array(feats), np.array(valid), np.array(costs)


def _expected_cost(w: np.ndarray, feats: np.ndarray, valid: np.ndarray, costs: np.ndarray,
                   lam: float) -> tuple[float, np.ndarray]:
    """Sum over boxes of the softmax-expected cost of their candidates, plus lam |w|^2, and
    its gradient."""
    s = np.where(valid, feats @ w, -1e9)
    e = np.exp(s - s.max(axis=1, keepdims=True)) * valid
    p = e / e.sum(axis=1, keepdims=True)
    expect = (p * costs).sum(axis=1)
    grad = np.einsum("nk,nkf->f", p * (costs - expect[:, None]), feats)
    return float(expect.sum() + lam * w @ w), grad + 2 * lam * w


def fit_layer_scorer(data: list[tuple[np.ndarray, np.ndarray, np.ndarray]], lam: float = SCORER_LAMBDA
                     ) -> np.ndarray:
    """The layer scorer's weights from `scorer_training_data` of one or more stores:
    minimise the expected squared position error of the softmax over each box's candidates
    (L-BFGS from "keep the rules' layer"; deterministic). Choosing by the argmax of these
    weights is what `estimate_distances` does."""
    from scipy.optimize import minimize

    from inference.depth_layers import LAYER_FEATURES

    feats, valid, costs = (np.concatenate([d[i] for d in data]) for i in range(3))
    w0 = np.zeros(feats.shape[2])
    w0[LAYER_FEATURES.index("chosen")] = SCORER_START_CHOSEN
    if not len(feats):
        return w0
    costs = np.where(valid, costs, 0.0)
    return minimize(_expected_cost, w0, args=(feats, valid, costs, lam), jac=True, method="L-BFGS-B").x


def scorer_cost(w: np.ndarray, data: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[float, float]:
    """Total squared error (m^2) over the boxes of `data` choosing by `w`'s argmax, and
    keeping the rules' layer: what the fit buys, box for box."""
    from inference.depth_layers import LAYER_FEATURES

    feats, valid, costs = data
    if not len(feats):
        return 0.0, 0.0
    rows = np.arange(len(feats))
    pick = np.where(valid, feats @ w, -np.inf).argmax(axis=1)
    chosen = feats[..., LAYER_FEATURES.index("chosen")] > 0
    # the scorer keeps the rules' layer unless its best candidate is another one
    cost = np.where(chosen[rows, pick], costs[rows, np.argmax(chosen & valid, axis=1)], costs[rows, pick])
    keep = costs[rows, np.argmax(chosen & valid, axis=1)]
    return float(cost.sum()), float(keep.sum())


# The refusal predictor's fit (inference.distance_refusal.REFUSAL_WEIGHTS): each reading's squared
# map-position error, from the estimator's own view of its box (`refusal_features`), by a
# log-linear mean (quasi-Poisson deviance, so exp of the fit is an expected squared error,
# not a median, and refusing above 1 m^2 is refusing an expected error above 1 m^2).
REFUSAL_LAMBDA = 100.0  # L2 penalty on standardised features (leave-one-seed-out deviance: 0.3-100 alike)
GROSS_SQ_M2 = 1.0  # a reading off by more than this is a gross miss: 1 m cannot tell the zones apart


def refusal_training_data(store: Any, progress: Callable[[float, str], None] | None = None,
                          settings: DistanceSettings | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per box of the store's synthetic frames with a reading (refusal off) and a ground
    truth: its REFUSAL_FEATURES (B, F) and its squared map-position error (B,)."""
    from dataclasses import replace

    from inference.distance import estimate_distances, range_factor
    from inference.distance_refusal import REFUSAL_FEATURES

    base = replace(settings or DistanceSettings(), keep_layer_features=True, force_layer=None,
                   refuse_unreliable=False)
    xs, ys = [], []
    for sf in scored_frames(store, progress):
        if sf.frame is None:
            continue
        _iid, objs, frame, world, intr, mount, pose, depth, boxes = sf
        assert depth is not None and boxes is not None  # (every reproduced frame has both)
        res = estimate_distances(boxes, [o["class"] for o in objs], depth, intr, mount, base)
        if res.refusal_features is None:
            continue
        xy = pose.base_to_map(res.point_base)[:, :2]
        rfac = range_factor(intr, mount)
        for j, o in enumerate(objs):
            gt = object_truth(frame, world, int(o["id"]), pose, rfac)
            if gt is None or res.method[j] == "none":
                continue
            xs.append(res.refusal_features[j])
            ys.append(float(np.sum((xy[j] - gt[0]) ** 2)))
    if not xs:
        return np.zeros((0, len(REFUSAL_FEATURES))), np.zeros(0)
    return np.array(xs), np.array(ys)


def fit_refusal(data: list[tuple[np.ndarray, np.ndarray]], lam: float = REFUSAL_LAMBDA) -> np.ndarray:
    """The refusal predictor's weights from `refusal_training_data` of one or more stores:
    log E[squared error] linear in the features, by minimising the quasi-Poisson deviance
    (sum exp(eta) - y eta) plus lam |w|^2 on standardised features (the bias unpenalised),
    L-BFGS from the mean; returned in the raw features' units (`predicted_sq_error` takes
    them as they are). Deterministic."""
    from scipy.optimize import minimize

    x = np.concatenate([d[0] for d in data])
    y = np.concatenate([d[1] for d in data])
    w = np.zeros(x.shape[1])
    if not len(y):
        return w
    mu, sd = x.mean(axis=0), x.std(axis=0)
    mu[0], sd[0] = 0.0, 1.0  # the bias column
    sd[sd < 1e-9] = 1.0
    z = (x - mu) / sd
    pen = np.ones(len(w))
    pen[0] = 0.0

    def obj(v: np.ndarray) -> tuple[float, np.ndarray]:
        eta = np.clip(z @ v, -30.0, 30.0)
        e = np.exp(eta)
        return float((e - y * eta).sum() + lam * (pen * v) @ v), z.T @ (e - y) + 2 * lam * pen * v

    w[0] = np.log(max(float(y.mean()), 1e-9))
    v = minimize(obj, w, jac=True, method="L-BFGS-B", options={"maxiter": 5000}).x
    raw = v / sd
    raw[0] -= float(mu @ raw)
    return raw


def refusal_figures(w: np.ndarray, data: tuple[np.ndarray, np.ndarray], threshold: float = 1.0) -> dict:
    """What refusing the readings `w` predicts worse than `threshold` m^2 does on `data`:
    readings before and after, refused, how many of those were really gross misses (over
    GROSS_SQ_M2; the precision), gross misses before and left, MSE before and after."""
    from inference.distance_refusal import predicted_sq_error

    x, y = data
    ref = predicted_sq_error(x, w) > threshold if len(y) else np.zeros(0, bool)
    gross = y > GROSS_SQ_M2
    return {"readings": len(y), "kept": int((~ref).sum()), "refused": int(ref.sum()),
            "refused_gross": int((ref & gross).sum()),
            "precision": float((ref & gross).sum() / ref.sum()) if ref.any() else None,
            "gross": int(gross.sum()), "gross_left": int((gross & ~ref).sum()),
            "mse_m2": float(y.mean()) if len(y) else None,
            "mse_kept_m2": float(y[~ref].mean()) if (~ref).any() else None}
