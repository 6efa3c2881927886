"""The grid read of a box's depth in one pass (`contact_samples`: horizontal range per
sample, floor-height samples dropped, counts within the floor-contact bound) and the count
and extremes of the samples inside a range window (`window_stats`). Separate kernels because
at 100 boxes a dozen (N, grid^2) array passes cost more than the rest of the estimator.
"""

from __future__ import annotations

import numpy as np

from inference.depth_layers.backend import HAVE_NUMBA, DepthLayerError

if HAVE_NUMBA:
    import numba

def contact_samples(depth_m: np.ndarray, rfac: np.ndarray, rise: np.ndarray, height: float, us: np.ndarray,
                    vs: np.ndarray, floor_m: float, floor_rel: float, bound: np.ndarray, backend: str = "auto",
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The contact statistic's grid read in one pass: for the grid pixels (rows vs (N, Gv) x
    columns us (N, G); Gv = G for the box grid, 1 for the row below the box) the horizontal
    range (depth * rfac, float32, NaN = no return), the same with floor-height samples
    (|height + range * rise| < floor_m + floor_rel * range) set to NaN, the flat pixel indices
    (N, Gv * G), the count of samples with a return and of
    non-floor samples within `bound` (N,). One pass instead of a dozen (N, G * G) array
    passes: at 100 boxes it pays for the dense near-part re-read (`refine_near_part`).
    backend: "auto" (numba when installed), "numba" or "numpy"; the same numbers (tests)."""
    if backend not in ("auto", "numba", "numpy"):
        raise DepthLayerError(f"contact samples: backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        if not HAVE_NUMBA:
            raise DepthLayerError("contact samples: backend 'numba' asked for but numba is not installed")
        return _contact_nb(np.ascontiguousarray(depth_m, np.float32), np.ascontiguousarray(rfac, np.float32),
                           np.ascontiguousarray(rise, np.float32), np.float32(height),
                           np.ascontiguousarray(us, np.int64), np.ascontiguousarray(vs, np.int64),
                           np.float32(floor_m), np.float32(floor_rel), np.asarray(bound, np.float64))
    n, g = us.shape
    w = depth_m.shape[1]
    flat = ((vs * w)[:, :, None] + us[:, None, :]).reshape(n, vs.shape[1] * g)
    samples = depth_m.ravel().take(flat) * rfac.ravel().take(flat)
    z = np.float32(height) + samples * rise.ravel().take(flat)
    with np.errstate(invalid="ignore"):
        floor_like = np.abs(z) < np.float32(floor_m) + np.float32(floor_rel) * samples
        obj = np.where(floor_like, np.nan, samples).astype(np.float32)
        n_in = (obj <= bound[:, None]).sum(axis=1)
    return samples, obj, flat, np.isfinite(samples).sum(axis=1), n_in


if HAVE_NUMBA:

    @numba.njit(cache=True, nogil=True)
    def _contact_nb(depth, rfac, rise, height, us, vs, floor_m, floor_rel, bound):  # pragma: no cover
        """`contact_samples` sample by sample, in float32 as numpy computes it."""
        n, g = us.shape
        gv = vs.shape[1]
        w = depth.shape[1]
        samples = np.empty((n, gv * g), np.float32)
        obj = np.empty((n, gv * g), np.float32)
        flat = np.empty((n, gv * g), np.int64)
        n_valid = np.zeros(n, np.int64)
        n_in = np.zeros(n, np.int64)
        for i in range(n):
            for a in range(gv):
                v = vs[i, a]
                for c in range(g):
                    u = us[i, c]
                    k = a * g + c
                    f = v * w + u
                    flat[i, k] = f
                    r = depth[v, u] * rfac[v, u]
                    samples[i, k] = r
                    if r == r:
                        n_valid[i] += 1
                        z = height + r * rise[v, u]
                        if abs(z) < floor_m + floor_rel * r:
                            obj[i, k] = np.nan
                        else:
                            obj[i, k] = r
                            if r <= bound[i]:
                                n_in[i] += 1
                    else:
                        obj[i, k] = np.nan
        return samples, obj, flat, n_valid, n_in


def window_stats(samples: np.ndarray, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray, backend: str = "auto",
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For the given rows of `samples` (N, M; NaN = none), the samples within [lo, hi] (per
    given row): their count, the column of the nearest, the nearest and the farthest value
    (inf / -inf where none). One pass per row: the floor-contact layer test of
    `estimate_distances` without (k, M) temporaries. backend: "auto", "numba", "numpy"."""
    if backend not in ("auto", "numba", "numpy"):
        raise DepthLayerError(f"window stats: backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    rows = np.asarray(rows, np.int64)
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        if not HAVE_NUMBA:
            raise DepthLayerError("window stats: backend 'numba' asked for but numba is not installed")
        return _window_stats_nb(samples, rows, np.asarray(lo, np.float64), np.asarray(hi, np.float64))
    x = samples[rows].astype(np.float64)
    with np.errstate(invalid="ignore"):
        inw = (x >= np.asarray(lo)[:, None]) & (x <= np.asarray(hi)[:, None])
    near = np.where(inw, x, np.inf)
    col = np.argmin(near, axis=1) if len(rows) else np.zeros(0, np.intp)
    return (inw.sum(axis=1), col.astype(np.int64), near.min(axis=1, initial=np.inf),
            np.where(inw, x, -np.inf).max(axis=1, initial=-np.inf))


if HAVE_NUMBA:

    @numba.njit(cache=True, nogil=True)
    def _window_stats_nb(samples, rows, lo, hi):  # pragma: no cover - compiled
        """`window_stats` row by row (float64 comparisons, as numpy's)."""
        k = rows.shape[0]
        m = samples.shape[1]
        cnt = np.zeros(k, np.int64)
        col = np.zeros(k, np.int64)
        vmin = np.full(k, np.inf)
        vmax = np.full(k, -np.inf)
        for i in range(k):
            r = rows[i]
            for j in range(m):
                x = np.float64(samples[r, j])
                if x >= lo[i] and x <= hi[i]:
                    cnt[i] += 1
                    if x < vmin[i]:
                        vmin[i] = x
                        col[i] = j
                    if x > vmax[i]:
                        vmax[i] = x
        return cnt, col, vmin, vmax
