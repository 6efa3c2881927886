"""Splitting a box's sorted depth samples into layers and choosing one: the rule-based
choices the distance estimator starts from (`object_layer`: the farthest large layer within
the floor-contact bound, with the test for a layer that continues below the box) and the
simpler statistics of the older estimators (`nearest_layer`, `robust_depth`). Kept together
because they share one idea, a layer is a sorted run whose gaps stay within
tol_m + tol_rel * range, and the numba kernel must give numpy's numbers exactly.
"""

from __future__ import annotations

import numpy as np

from inference.depth_layers.backend import HAVE_NUMBA, DepthLayerError

if HAVE_NUMBA:
    import numba

def robust_depth(samples: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Row-wise q-th percentile of the finite samples (numpy's linear interpolation), and the
    number of finite samples per row. Rows without any finite sample give NaN."""
    val, n, _ = robust_with_index(samples, q)
    return val, n


def nearest_layer(samples: np.ndarray, fraction: float, tol_m: float, tol_rel: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: the median of the nearest run of sorted samples spanning at most
    tol_m + tol_rel * range and holding >= fraction of the row's finite samples; the count of
    finite samples; and the column of the sample returned. Vectorised: rows are offset so one
    searchsorted over the flattened array finds every window's end."""
    s = np.where(np.isfinite(samples), samples, np.inf)
    order = np.argsort(s, axis=1)
    s = np.take_along_axis(s, order, axis=1)
    n_rows, m = s.shape
    n = np.isfinite(s).sum(axis=1)
    if n_rows == 0:
        return np.zeros(0), n, np.zeros(0, np.intp)
    big = 1e6
    off = (np.arange(n_rows) * big)[:, None]
    fin = np.where(np.isfinite(s), s, big / 2)  # invalid samples sort last within their row
    flat = (fin + off).ravel()
    ends = np.searchsorted(flat, (fin + tol_m + tol_rel * fin + off).ravel(), side="right").reshape(n_rows, m)
    count = ends - (np.arange(n_rows)[:, None] * m + np.arange(m)[None, :])
    count = np.minimum(count, n[:, None] - np.arange(m)[None, :])  # never past the finite ones
    need = np.maximum(1, np.ceil(fraction * n))[:, None]
    ok = (count >= need) & (np.arange(m)[None, :] < n[:, None])
    start = np.argmax(ok, axis=1)
    rows = np.arange(n_rows)
    mid = np.minimum(start + count[rows, start] // 2, np.maximum(n - 1, 0))
    val = np.where((n > 0) & ok.any(axis=1), s[rows, mid], np.nan)
    return val, n, order[rows, mid]


def object_layer(samples: np.ndarray, bound: np.ndarray, farthest_rows: np.ndarray, fraction: float | np.ndarray,
                  tol_m: float, tol_rel: float, q: float, below: np.ndarray | None = None,
                  check: np.ndarray | None = None, spill_count: float = 0.0, backend: str = "auto",
                  sorted_samples: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The depth layer that belongs to the boxed object, per row; its q-th percentile (the
    object's near part), the count of samples considered, the column of the sample
    returned, the layer's nearest and farthest range (what `layer_near_part` reads), and
    which rows saw only an occluder (`below`, below).

    A row's samples (NaN = none) are split into depth layers: sorted runs whose consecutive
    gaps stay within tol_m + tol_rel * range, so a receding surface stays one layer and an
    occluder in front of it is another. Samples farther than `bound` (the floor contact of the
    box's bottom edge, inf when unknown) cannot be the object: an object standing on the floor
    is nowhere beyond the point where the ray through its lowest pixel meets the floor, so
    what lies beyond is floor or background seen past it. Of the layers that remain, each
    holding at least `fraction` of them: in `farthest_rows` the FARTHEST (an occluder or
    clutter inside the box is in front of the object, never behind it), elsewhere the nearest
    (the robot's safe side). No layer that large: the largest.

    Vectorised without per-layer tables: after one sort, each sample's layer start comes from
    a running maximum of the gap positions, so the count into its layer is known elementwise;
    a layer is large when that count reaches the threshold somewhere in it.

    `below` (N, k): ranges read just below each box's lower edge (NaN: none or floor). In
    the `check` rows, a chosen layer holding more than `spill_count` of them continues below
    the box, so it is something in front of the object (the box outlines the object's own
    pixels): the next layer in front of it is taken instead (the farthest large one, else the
    largest), and with none left the row is hidden (NaN).

    backend: "auto" (numba when installed: after numpy's sort, one pass per row instead of
    some twenty array passes), "numba" or "numpy"; both give the same results (tests).
    sorted_samples: `np.sort(samples, axis=1)` (NaN last) when the caller has it (the
    estimator sorts a frame's samples once for this and `score_layers`): the samples within
    `bound` are then a prefix of each sorted row, so masking the rest to inf gives the sorted
    bounded rows without a sort of their own (the same values)."""
    if backend not in ("auto", "numba", "numpy"):
        raise DepthLayerError(f"layer split: backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    # each row sorted (NaN last): the samples within the bound are a prefix of it
    s = np.sort(samples, axis=1) if sorted_samples is None else sorted_samples
    rows_n, m = s.shape
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        if not HAVE_NUMBA:
            raise DepthLayerError("layer split: backend 'numba' asked for but numba is not installed")
        s = np.ascontiguousarray(s, np.result_type(samples))
        t = s.dtype.type
        no_below = below is None or check is None
        bl = np.zeros((rows_n, 0), s.dtype) if no_below else np.ascontiguousarray(below, s.dtype)
        ck = np.zeros(rows_n, bool) if no_below else np.asarray(check, bool)
        fr = np.asarray(fraction, np.float64)
        fr = np.full(rows_n, fr) if fr.ndim == 0 else np.ascontiguousarray(np.broadcast_to(fr, (rows_n,)))
        return _object_layer_nb(np.ascontiguousarray(samples, s.dtype), s, np.asarray(bound, np.float64),
                                np.asarray(farthest_rows, bool), fr, t(tol_m), t(tol_rel), float(q), bl, ck,
                                float(spill_count))
    s = np.where(s <= bound[:, None], s, np.inf)  # the rest cannot be the object
    fin = np.isfinite(s)
    n = fin.sum(axis=1)
    if rows_n == 0 or m == 0:
        z = np.zeros(rows_n)
        return z, n, np.zeros(rows_n, np.intp), z, z, np.zeros(rows_n, bool)
    pos = np.arange(m, dtype=np.int32)  # small dtypes: temporaries stay cache-sized
    with np.errstate(invalid="ignore"):
        brk = np.diff(s, axis=1) > tol_m + tol_rel * s[:, :-1]  # a new layer starts after i
    starts = np.ones(s.shape, bool)
    starts[:, 1:] = brk | ~fin[:, 1:]
    first = np.maximum.accumulate(np.where(starts, pos, 0), axis=1)
    run = pos - first + 1  # samples so far in this sample's layer
    need = np.maximum(2, np.ceil(fraction * n))
    big = (run >= need[:, None]) & fin
    any_big = big.any(axis=1)
    rows = np.arange(rows_n)
    far_i = m - 1 - np.argmax(big[:, ::-1], axis=1)
    near_i = np.argmax(big, axis=1)
    i = np.where(farthest_rows, far_i, near_i)
    # no layer that large: the largest one (its last sample has the largest run)
    i = np.where(any_big, i, np.argmax(np.where(fin, run, 0), axis=1))
    f0 = first[rows, i]
    after = starts & (pos > f0[:, None])
    end = np.where(after.any(axis=1), np.argmax(after, axis=1), m)
    end = np.minimum(end, np.maximum(n, f0 + 1))
    hidden = np.zeros(rows_n, bool)
    if below is not None and check is not None and np.any(check):
        hi0 = s[rows, np.maximum(end - 1, f0)]
        tol = (tol_m + tol_rel * hi0)[:, None]
        with np.errstate(invalid="ignore"):
            same = (below >= s[rows, f0][:, None] - tol) & (below <= hi0[:, None] + tol)
        k = np.flatnonzero(check & (same.sum(axis=1) > spill_count) & (n > 0))
        if len(k):
            # every other layer: the farthest large one, else the largest
            other = fin[k] & ((pos < f0[k, None]) | (pos >= end[k, None]))
            prev = big[k] & other
            i2 = np.where(prev.any(axis=1), m - 1 - np.argmax(prev[:, ::-1], axis=1),
                          np.argmax(np.where(other, run[k], 0), axis=1))
            f2 = first[k, i2]
            after2 = starts[k] & (pos > f2[:, None])
            e2 = np.where(after2.any(axis=1), np.argmax(after2, axis=1), m)
            hidden[k] = ~other.any(axis=1)  # nothing else in the box
            f0[k], end[k] = f2, np.minimum(e2, np.maximum(n[k], f2 + 1))
    c = end - f0
    j = np.minimum(f0 + np.floor(q / 100.0 * np.maximum(c - 1, 0)).astype(np.intp), m - 1)
    val = np.where((n > 0) & ~hidden, s[rows, j], np.nan)
    col = np.argmax(samples == val[:, None], axis=1)
    return val, n, col, s[rows, f0], s[rows, np.maximum(end - 1, f0)], hidden

if HAVE_NUMBA:

    @numba.njit(cache=True, nogil=True)
    def _layer_end(starts, f0, n):  # pragma: no cover - compiled
        """One past the last sample of the layer starting at f0 (sorted samples; `starts`
        marks where layers begin, set for the n finite ones, which end a layer too), never
        past them."""
        for k in range(f0 + 1, n):
            if starts[k]:
                return k
        return max(n, f0 + 1)

    @numba.njit(cache=True, nogil=True)
    def _object_layer_nb(samples, s, bound, farthest_rows, fraction, tol_m, tol_rel, q, below, check,
                         spill_count):  # pragma: no cover - compiled
        """`object_layer` after its sort (s, NaN last; not masked by `bound`), row by row: the
        same layers, choice, crossing test, second choice, percentile, column and bounds. The
        samples within the bound are the prefix of each sorted row, and only it is walked
        (what numpy sees as inf past it starts a layer of its own and is never large)."""
        rows_n, m = s.shape
        val = np.full(rows_n, np.nan)
        nn = np.zeros(rows_n, np.int64)
        col = np.zeros(rows_n, np.int64)
        lo = np.zeros(rows_n, s.dtype)
        hi = np.zeros(rows_n, s.dtype)
        hidden = np.zeros(rows_n, np.bool_)
        first = np.zeros(m, np.int64)
        starts = np.zeros(m, np.bool_)
        big = np.zeros(m, np.bool_)
        run = np.zeros(m, np.int64)
        for r in range(rows_n):
            if m == 0:
                continue
            n = 0
            bd = bound[r]
            while n < m and s[r, n] <= bd and np.isfinite(s[r, n]):
                n += 1
            nn[r] = n
            if n == 0:  # nothing within the bound: numpy's row is all inf
                lo[r] = hi[r] = np.inf
                continue
            need = max(2.0, np.ceil(fraction[r] * n))
            fst = 0
            first_big = -1
            last_big = -1
            maxrun = 0
            maxrun_i = 0
            for k in range(n):
                st = True
                if k > 0:
                    st = s[r, k] - s[r, k - 1] > tol_m + tol_rel * s[r, k - 1]
                starts[k] = st
                if st:
                    fst = k
                first[k] = fst
                run[k] = k - fst + 1
                big[k] = run[k] >= need
                if big[k]:
                    if first_big < 0:
                        first_big = k
                    last_big = k
                if run[k] > maxrun:
                    maxrun = run[k]
                    maxrun_i = k
            if first_big >= 0:
                i = last_big if farthest_rows[r] else first_big
            else:
                i = maxrun_i
            f0 = first[i]
            end = _layer_end(starts, f0, n)
            hid = False
            if check[r]:
                lo0 = s[r, f0]
                hi0 = s[r, max(end - 1, f0)]
                tol = tol_m + tol_rel * hi0
                cnt = 0
                for k in range(below.shape[1]):
                    x = below[r, k]
                    if x >= lo0 - tol and x <= hi0 + tol:
                        cnt += 1
                if cnt > spill_count:
                    best_big = -1
                    best_run = 0
                    best_run_i = 0
                    anyother = False
                    for k in range(n):
                        if k >= f0 and k < end:
                            continue
                        anyother = True
                        if big[k]:
                            best_big = k
                        if run[k] > best_run:
                            best_run = run[k]
                            best_run_i = k
                    i2 = best_big if best_big >= 0 else best_run_i
                    hid = not anyother
                    f0 = first[i2]
                    end = _layer_end(starts, f0, n)
            hidden[r] = hid
            c = end - f0
            j = min(f0 + int(np.floor(q / 100.0 * max(c - 1, 0))), m - 1)
            lo[r] = s[r, f0]
            hi[r] = s[r, max(end - 1, f0)]
            if not hid:
                v = s[r, j]
                val[r] = v
                for k in range(m):
                    if samples[r, k] == v:
                        col[r] = k
                        break
        return val, nn, col, lo, hi, hidden

def robust_with_index(samples: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """As robust_depth, plus per row the column of the sample at (the lower side of) the
    percentile, so the caller knows which pixel the distance came from."""
    raw = np.where(np.isfinite(samples), samples, np.inf)
    s = np.sort(raw, axis=1)  # a sort and one comparison: cheaper than argsort + gather
    n = np.isfinite(s).sum(axis=1)
    pos = (q / 100.0) * np.maximum(n - 1, 0)
    lo = np.floor(pos).astype(np.intp)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    rows = np.arange(len(s))
    frac = pos - lo
    with np.errstate(invalid="ignore"):
        val = s[rows, lo] * (1 - frac) + np.where(frac > 0, s[rows, hi] * frac, 0.0)
    val = np.where(n > 0, val, np.nan)
    pick = np.argmax(raw == s[rows, lo][:, None], axis=1) if len(s) else np.zeros(0, np.intp)
    return val, n, pick
