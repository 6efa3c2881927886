"""Safe-distance benchmark: 100 boxes on one 640x480 depth frame.

Ours (inference.distance.estimate_distances: sampled grid, one sort, vectorised) against the
naive baseline measured in the same run: a Python loop over boxes taking np.median of the valid
depth in each box's inner region. Target: <= 2 ms per frame for ours. `ratio` = ours / baseline
time (lower is better).
"""

from __future__ import annotations

import time

import numpy as np

from inference.camera import CameraMount, Intrinsics
from inference.depth import from_metres, to_metres
from inference.distance import DistanceSettings, estimate_distances, range_factor


def _frame(rng: np.random.Generator) -> np.ndarray:
    """A corridor-like depth frame in uint16 mm: slanted planes, blobs, 10 % dropouts."""
    v, u = np.mgrid[0:480, 0:640].astype(np.float32)
    d = 1.0 + 4.0 * (1 - v / 480) + 0.5 * np.sin(u / 50)
    for _ in range(20):
        cx, cy, r = rng.uniform(0, 640), rng.uniform(0, 480), rng.uniform(20, 80)
        d = np.where((u - cx) ** 2 + (v - cy) ** 2 < r * r, rng.uniform(0.5, 3), d)
    d[rng.random(d.shape) < 0.1] = np.nan
    return from_metres(d)


def _boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    x1, y1 = rng.uniform(0, 600, n), rng.uniform(0, 440, n)
    w, h = rng.uniform(10, 250, n), rng.uniform(10, 250, n)
    return np.stack([x1, y1, np.minimum(x1 + w, 640), np.minimum(y1 + h, 480)], 1)


def naive(boxes: np.ndarray, depth_m: np.ndarray, inner: float = 0.5) -> np.ndarray:
    out = np.full(len(boxes), np.nan)
    for i, (x1, y1, x2, y2) in enumerate(boxes):
        cx, cy, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, inner * (x2 - x1) / 2, inner * (y2 - y1) / 2
        reg = depth_m[int(cy - hh) : int(np.ceil(cy + hh)), int(cx - hw) : int(np.ceil(cx + hw))]
        vals = reg[np.isfinite(reg)]
        if vals.size:
            out[i] = np.median(vals)
    return out


def _time(fn, reps: int) -> float:
    fn()
    best = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best.append(time.perf_counter() - t)
    return float(np.median(best)) * 1e3, float(np.min(best)) * 1e3


def run(full: bool = False) -> dict:
    rng = np.random.default_rng(0)
    intr, mount = Intrinsics.d435i(), CameraMount(height=0.6, pitch=np.deg2rad(10))
    raw = _frame(rng)
    depth = to_metres(raw)
    n_boxes = 100
    boxes = _boxes(rng, n_boxes)
    classes = ["person", "glass_door", "staircase", "furniture"] * (n_boxes // 4)
    reps = 400 if full else 60
    settings = DistanceSettings()
    ours_med, ours_min = _time(lambda: estimate_distances(boxes, classes, depth, intr, mount, settings), reps)
    conv_med, _ = _time(lambda: to_metres(raw), reps)
    base_med, base_min = _time(lambda: naive(boxes, depth), reps)
    # agreement of the sampled grid with the exact median over every inner pixel (both on
    # horizontal range, so only the sampling differs)
    same = DistanceSettings(statistic="median", bottom_classes=())  # the naive loop reads the inner region
    med = estimate_distances(boxes, classes, depth, intr, mount, same).range_m
    exact = naive(boxes, depth * range_factor(intr, mount))
    ok = np.isfinite(med) & np.isfinite(exact)
    rel = np.abs(med[ok] - exact[ok]) / exact[ok]
    rows = [
        ("ours: estimate_distances (float metres in)", ours_med, ours_min),
        ("uint16 mm -> metres conversion (once per frame)", conv_med, conv_med),
        ("baseline: per-box np.median loop", base_med, base_min),
    ]
    print(f"distance benchmark: {n_boxes} boxes on 640x480, {reps} reps")
    print(f"{'arm':52s} {'median ms':>10s} {'min ms':>8s}")
    for name, a, b in rows:
        print(f"{name:52s} {a:10.3f} {b:8.3f}")
    print(f"ratio ours/baseline: {ours_med / base_med:.3f}; target ours <= 2 ms: "
          f"{'met' if ours_med <= 2.0 else 'NOT met'}")
    print(f"sampled-grid median vs exact inner-region median, relative gap: p95 {np.percentile(rel, 95):.4f}")
    return {
        "boxes": n_boxes,
        "ours_ms": ours_med,
        "ours_min_ms": ours_min,
        "ours_with_conversion_ms": ours_med + conv_med,
        "baseline": "per-box np.median loop",
        "baseline_ms": base_med,
        "ratio": ours_med / base_med,
        "target_ms": 2.0,
        "median_gap_p95": float(np.percentile(rel, 95)),
    }
