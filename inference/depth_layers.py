"""Depth layers inside a box: the kernels the safe-distance estimator (inference/distance.py)
is built on, kept apart from its rules about floors, glass and reach.

A box's depth samples (rows of N boxes x grid^2 samples, horizontal ranges in metres, NaN = no
return) are sorted and split into layers: runs whose consecutive gaps stay within
tol_m + tol_rel * range, so a receding surface stays one layer and an occluder in front of it
is another. `object_layer` chooses the layer that is the boxed object, `layer_near_part` reads
its near part through the sensor noise, `nearest_layer` and `robust_depth` are the simpler
statistics of the older estimators, and `score_layers` the learned second look at every
layer of a box (see inference.distance: DistanceSettings.layer_weights), `support_below` the
test that tells a desk or table top an object stands on from an occluder in front of it
(both continue below the box's lower edge). Everything is
vectorised over boxes; the kernels that dominate at 100 boxes also run row by row in numba
when it is installed, with the same results (tests/test_distance_noise.py and
tests/test_distance_scorer.py compare them).
"""

from __future__ import annotations

import numpy as np

from labeling.errors import HazardnavError

try:  # numba is optional at run time: the layer smoothing falls back to numpy
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None
    HAVE_NUMBA = False



class DepthLayerError(HazardnavError):
    """A bad argument to a depth-layer kernel (the backend name)."""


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


def object_layer(samples: np.ndarray, bound: np.ndarray, farthest_rows: np.ndarray, fraction: float,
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


def layer_near_part(samples: np.ndarray, lo: np.ndarray, hi: np.ndarray, grid: int, q: float,
                     backend: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """The near part of each row's chosen layer (samples within [lo, hi]) read through the
    sensor's noise: each layer sample is averaged with its 3 x 3 grid neighbours in the same
    layer, then the q-th percentile is taken, with the column it came from. A low percentile
    of raw samples is mostly noise at range (sigma grows with z^2: 0.16 m at 8 m, and the
    5th percentile of one surface lies 1.6 sigma in front of it); averaging nine samples
    thirds that, and only same-layer neighbours are averaged, so an edge keeps its range.
    Rows without a layer give NaN. backend: "auto" (numba when installed: one pass instead
    of a dozen array passes, a quarter of the time at 100 boxes), "numba" or "numpy"."""
    n_rows = len(samples)
    if n_rows == 0:
        return np.zeros(0), np.zeros(0, np.intp)
    if backend not in ("auto", "numba", "numpy"):
        raise DepthLayerError(f"layer smoothing: backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        if not HAVE_NUMBA:
            raise DepthLayerError("layer smoothing: backend 'numba' asked for but numba is not installed")
        return _near_part_nb(np.ascontiguousarray(samples), np.asarray(lo, samples.dtype),
                             np.asarray(hi, samples.dtype), grid, float(q))
    with np.errstate(invalid="ignore"):
        ok = (samples >= lo[:, None]) & (samples <= hi[:, None])
    # separable 3 x 3 sums of the layer's values and of its members (zero-padded borders),
    # written in place: at 100 boxes each temporary costs more than the arithmetic
    v = np.zeros((n_rows, grid + 2, grid + 2), np.float32)
    w = np.zeros((n_rows, grid + 2, grid + 2), np.float32)
    ok3 = ok.reshape(n_rows, grid, grid)
    np.copyto(v[:, 1:-1, 1:-1], samples.reshape(n_rows, grid, grid), where=ok3)
    np.copyto(w[:, 1:-1, 1:-1], ok3)
    vr = v[:, :, :-2] + v[:, :, 1:-1]
    vr += v[:, :, 2:]
    wr = w[:, :, :-2] + w[:, :, 1:-1]
    wr += w[:, :, 2:]
    tot = vr[:, :-2] + vr[:, 1:-1]
    tot += vr[:, 2:]
    num = wr[:, :-2] + wr[:, 1:-1]
    num += wr[:, 2:]
    sm = np.full((n_rows, grid * grid), np.inf, np.float32)
    np.divide(tot.reshape(n_rows, -1), num.reshape(n_rows, -1), out=sm, where=ok)
    c = ok.sum(axis=1)
    j = np.floor(q / 100.0 * np.maximum(c - 1, 0)).astype(np.intp)
    k = int(j.max()) + 1  # a low percentile: only the k smallest per row are needed sorted
    part = np.sort(np.partition(sm, k - 1, axis=1)[:, :k] if k < sm.shape[1] else sm, axis=1)
    val = part[np.arange(n_rows), j]
    col = np.argmax(sm == val[:, None], axis=1)
    return np.where(c > 0, val, np.nan), col


if HAVE_NUMBA:

    @numba.njit(cache=True, nogil=True)
    def _near_part_nb(samples, lo, hi, grid, q):  # pragma: no cover - compiled
        """`layer_near_part` row by row: the same sums (float64), percentile and column."""
        n, m = samples.shape
        g2 = grid + 2
        val = np.full(n, np.nan)
        col = np.zeros(n, np.int64)
        sm = np.empty(m, np.float64)
        vp = np.zeros((g2, g2))  # padded values and member counts, then row sums of both
        wp = np.zeros((g2, g2))
        vr = np.zeros((g2, grid))
        wr = np.zeros((g2, grid))
        for r in range(n):
            c = 0
            lo_r, hi_r = lo[r], hi[r]
            for i in range(grid):
                for jj in range(grid):
                    # without a branch on the sample (mispredicted ones cost more than the sums)
                    x = samples[r, i * grid + jj]
                    inl = (x >= lo_r) & (x <= hi_r)  # NaN compares False
                    vp[i + 1, jj + 1] = x if inl else 0.0
                    wp[i + 1, jj + 1] = 1.0 if inl else 0.0
                    c += inl
            if c == 0:
                continue
            for i in range(g2):  # separable 3 x 3 sums: along each row, then down the columns
                for jj in range(grid):
                    vr[i, jj] = vp[i, jj] + vp[i, jj + 1] + vp[i, jj + 2]
                    wr[i, jj] = wp[i, jj] + wp[i, jj + 1] + wp[i, jj + 2]
            for i in range(grid):
                for jj in range(grid):
                    # (a member's count is >= 1; the max only keeps the others' division defined)
                    mean = ((vr[i, jj] + vr[i + 1, jj] + vr[i + 2, jj])
                            / max(wr[i, jj] + wr[i + 1, jj] + wr[i + 2, jj], 1.0))
                    sm[i * grid + jj] = mean if wp[i + 1, jj + 1] > 0.0 else np.inf
            # the j-th smallest (a low percentile: j is small) by insertion into j + 1 slots
            j = int(np.floor(q / 100.0 * (c - 1)))
            best = np.full(j + 1, np.inf)
            for k in range(m):
                x = sm[k]
                if x < best[j]:
                    p = j
                    while p > 0 and best[p - 1] > x:
                        best[p] = best[p - 1]
                        p -= 1
                    best[p] = x
            v = best[j]
            val[r] = v
            for k in range(m):
                if sm[k] == v:
                    col[r] = k
                    break
        return val, col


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


def refine_near_part(depth_m: np.ndarray, rfac: np.ndarray, rise: np.ndarray, height: float,
                     pix: np.ndarray, lo: np.ndarray, hi: np.ndarray, rows: np.ndarray, boxes: np.ndarray,
                     radius_u: np.ndarray, radius_v: np.ndarray, half: int, tol_m: float, tol_rel: float,
                     floor_m: float, floor_rel: float, backend: str = "auto",
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The near part of a chosen layer re-read on every pixel around the grid's pick: the
    grid samples a large box only every few pixels, so its nearest sample can miss the
    object's nearest pixels, and it averages noise over neighbours a grid cell apart (on a
    receding surface that is a bias). Around pixel `pix` (flat index), within
    radius_u x radius_v pixels and the box (xyxy, integer pixel bounds), the pixels whose
    horizontal range (depth * rfac) lies in the layer [lo, hi] widened by the layer
    tolerance and that are not floor (|height + range * rise| below floor_m + floor_rel *
    range) are each averaged with their same-layer neighbours in a (2 half + 1)^2 window;
    the nearest of those averages and its pixel are returned (rows not in `rows`, or with
    no such pixel: NaN and `pix`). backend: "auto" (numba when installed), "numba", "numpy"."""
    if backend not in ("auto", "numba", "numpy"):
        raise DepthLayerError(f"near-part refinement: backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    n = len(pix)
    args = (np.ascontiguousarray(depth_m, np.float32), np.ascontiguousarray(rfac, np.float32),
            np.ascontiguousarray(rise, np.float32), float(height), np.asarray(pix, np.int64),
            np.asarray(lo, np.float64), np.asarray(hi, np.float64), np.asarray(rows, np.bool_),
            np.ascontiguousarray(boxes, np.int64), np.asarray(radius_u, np.int64),
            np.asarray(radius_v, np.int64), int(half), float(tol_m), float(tol_rel), float(floor_m),
            float(floor_rel))
    if n == 0:
        return np.zeros(0), np.zeros(0, np.int64)
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        if not HAVE_NUMBA:
            raise DepthLayerError("near-part refinement: backend 'numba' asked for but numba is not installed")
        return _refine_nb(*args)
    return _refine_np(*args)


def _refine_window(depth, rfac, rise, height, p, lo, hi, box, ru, rv, tol_m, tol_rel, floor_m, floor_rel):
    """Window bounds and the layer's members in it (numpy; shared by the reference path)."""
    h, w = depth.shape
    u0, v0 = p % w, p // w
    x0, x1 = max(u0 - ru, box[0], 0), min(u0 + ru + 1, box[2], w)
    y0, y1 = max(v0 - rv, box[1], 0), min(v0 + rv + 1, box[3], h)
    r = depth[y0:y1, x0:x1].astype(np.float64) * rfac[y0:y1, x0:x1]
    with np.errstate(invalid="ignore"):
        mem = ((r >= lo - (tol_m + tol_rel * lo)) & (r <= hi + (tol_m + tol_rel * hi))
               & (np.abs(height + r * rise[y0:y1, x0:x1]) >= floor_m + floor_rel * r))
    return x0, y0, r, mem


def _refine_np(depth, rfac, rise, height, pix, lo, hi, rows, boxes, radius_u, radius_v, half, tol_m,
               tol_rel, floor_m, floor_rel):
    """`refine_near_part` box by box in numpy (the reference the numba kernel is checked on)."""
    n, w = len(pix), depth.shape[1]
    val, col = np.full(n, np.nan), pix.astype(np.int64).copy()
    for i in np.flatnonzero(rows):
        x0, y0, r, mem = _refine_window(depth, rfac, rise, height, int(pix[i]), lo[i], hi[i], boxes[i],
                                        int(radius_u[i]), int(radius_v[i]), tol_m, tol_rel, floor_m, floor_rel)
        if not mem.any():
            continue
        v = np.pad(np.where(mem, r, 0.0), half)
        c = np.pad(mem.astype(np.float64), half)
        k = 2 * half + 1
        sv = np.lib.stride_tricks.sliding_window_view(v, (k, k)).sum(axis=(2, 3))
        sc = np.lib.stride_tricks.sliding_window_view(c, (k, k)).sum(axis=(2, 3))
        m = np.where(mem, sv / np.maximum(sc, 1.0), np.inf)
        j = int(np.argmin(m))
        jy, jx = divmod(j, m.shape[1])
        val[i], col[i] = m.flat[j], (y0 + jy) * w + x0 + jx
    return val, col


if HAVE_NUMBA:

    @numba.njit(cache=True, nogil=True)
    def _refine_nb(depth, rfac, rise, height, pix, lo, hi, rows, boxes, radius_u, radius_v, half, tol_m,
                   tol_rel, floor_m, floor_rel):  # pragma: no cover - compiled
        """`refine_near_part` row by row: members, then a summed-area table of the window for
        the (2 half + 1)^2 same-layer means; the same numbers as `_refine_np`. Buffers are
        allocated once, for the largest window."""
        n = pix.shape[0]
        h, w = depth.shape
        val = np.full(n, np.nan)
        col = pix.copy()
        mu = 1
        mv = 1
        for i in range(n):
            mu = max(mu, 2 * radius_u[i] + 1)
            mv = max(mv, 2 * radius_v[i] + 1)
        sv = np.zeros((mv + 1, mu + 1))
        sc = np.zeros((mv + 1, mu + 1), np.int32)
        mem = np.zeros((mv, mu), np.bool_)
        for i in range(n):
            if not rows[i]:
                continue
            u0, v0 = pix[i] % w, pix[i] // w
            x0 = max(u0 - radius_u[i], boxes[i, 0], 0)
            x1 = min(u0 + radius_u[i] + 1, boxes[i, 2], w)
            y0 = max(v0 - radius_v[i], boxes[i, 1], 0)
            y1 = min(v0 + radius_v[i] + 1, boxes[i, 3], h)
            ww, hh = x1 - x0, y1 - y0
            if ww <= 0 or hh <= 0:
                continue
            lo_t = lo[i] - (tol_m + tol_rel * lo[i])
            hi_t = hi[i] + (tol_m + tol_rel * hi[i])
            anym = False
            for x in range(ww + 1):
                sv[0, x] = 0.0
                sc[0, x] = 0
            for y in range(hh):
                rowv = 0.0
                rowc = 0
                sv[y + 1, 0] = 0.0
                sc[y + 1, 0] = 0
                yy = y0 + y
                for x in range(ww):
                    d = depth[yy, x0 + x]
                    m = False
                    if d == d:
                        r = d * np.float64(rfac[yy, x0 + x])
                        if (r >= lo_t and r <= hi_t
                                and abs(height + r * rise[yy, x0 + x]) >= floor_m + floor_rel * r):
                            m = True
                            rowv += r
                            rowc += 1
                            anym = True
                    mem[y, x] = m
                    sv[y + 1, x + 1] = sv[y, x + 1] + rowv
                    sc[y + 1, x + 1] = sc[y, x + 1] + rowc
            if not anym:
                continue
            best = np.inf
            bj = 0
            for y in range(hh):
                ya, yb = max(y - half, 0), min(y + half + 1, hh)
                for x in range(ww):
                    if not mem[y, x]:
                        continue
                    xa, xb = max(x - half, 0), min(x + half + 1, ww)
                    t = sv[yb, xb] - sv[ya, xb] - sv[yb, xa] + sv[ya, xa]
                    c = sc[yb, xb] - sc[ya, xb] - sc[yb, xa] + sc[ya, xa]
                    m2 = t / c
                    if m2 < best:
                        best = m2
                        bj = (y0 + y) * w + x0 + x
            val[i] = best
            col[i] = bj
        return val, col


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


# The learned layer scorer's features, one row per candidate layer (`score_layers`); the
# weights live in inference.distance (LAYER_SCORER_WEIGHTS) and are refit by
# app.experiments.distance.fit_layer_scorer.
LAYER_FEATURES: tuple[str, ...] = (
    "share", "share_obj", "logratio", "inbound", "abslogratio", "rmin", "rmax", "rmean", "cspan", "spill",
    "chosen", "farthest", "nearest", "logmed", "above_share", "transp_logratio", "fext_rmax", "far10",
    "cut_nearest", "fext_logratio", "beyond_share", "rs_top", "rs_left", "rs_right", "rs_max", "clean",
    "clean_share", "chosen_spilly", "clean_fext", "clean_transp", "clean_sides",
)
N_LAYER_FEATURES = len(LAYER_FEATURES)


def _ring_value(depth, rfac, rise, height, floor_m, floor_rel, u, v):  # pragma: no cover - compiled
    """Horizontal range at pixel (u, v) outside a box: NaN when outside the image, without a
    return, or at floor height (float32 arithmetic, as the grid read's). Without a branch on
    the depth read (the comparison is False for NaN): a mispredicted branch per pixel cost
    eight times the reads."""
    h, w = depth.shape
    if u < 0 or u >= w or v < 0 or v >= h:
        return np.nan
    r = depth[v, u] * rfac[v, u]
    keep = abs(height + r * rise[v, u]) >= floor_m + floor_rel * r
    return np.float64(r) if keep else np.nan


def _score_layers_py(obj, srt, below, depth, rfac, rise, height, floor_m, floor_rel, boxes, offset, lo_c, hi_c,
                     bound, r_floor, flags, active, weights, grid, tol_m, tol_rel, kmax, feats,
                     force):  # pragma: no cover - compiled when numba is installed
    """`score_layers` row by row (compiled by numba when installed, else run as Python).
    `srt`: each row of `obj` sorted (NaN last)."""
    n, m = obj.shape
    nf = weights.shape[0]
    new_lo = np.full(n, np.nan)
    new_hi = np.full(n, np.nan)
    ncand = np.zeros(n, np.int64)
    starts = np.empty(m + 1, np.int64)
    cnts = np.empty(m, np.int64)
    keep = np.zeros(m, np.bool_)
    st = np.zeros((kmax + 1, 10))  # row kmax: where samples outside every candidate go
    f = np.zeros((kmax, nf))
    ring = np.empty((3, grid))
    fin3 = np.zeros(3)
    g1 = grid - 1.0
    keep_feats = feats.shape[0] == n
    for r in range(n):
        if not active[r]:
            continue
        c = 0
        while c < m and srt[r, c] == srt[r, c]:
            c += 1
        if c == 0:
            continue
        # layers: runs of the sorted samples whose gaps stay within the tolerance
        starts[0] = 0
        ns = 1
        for k in range(1, c):
            a_, b_ = float(srt[r, k - 1]), float(srt[r, k])  # (in float64, as the fit's features)
            if b_ - a_ > tol_m + tol_rel * a_:
                starts[ns] = k
                ns += 1
        starts[ns] = c
        for q in range(ns):
            cnts[q] = starts[q + 1] - starts[q]
            keep[q] = False
        # the kmax largest of two or more samples (the nearer first among equals), range order
        for _ in range(kmax):
            bq = -1
            for q in range(ns):
                if not keep[q] and cnts[q] >= 2 and (bq < 0 or cnts[q] > cnts[bq]):
                    bq = q
            if bq < 0:
                break
            keep[bq] = True
        nc = 0
        tot = 0.0
        for q in range(ns):
            if not keep[q]:
                continue
            a, b = starts[q], starts[q + 1]
            st[nc, 0], st[nc, 1] = float(srt[r, a]), float(srt[r, b - 1])
            st[nc, 2], st[nc, 3] = float(srt[r, (a + b - 1) // 2]), b - a
            st[nc, 4], st[nc, 5], st[nc, 6], st[nc, 7], st[nc, 8] = grid, -1.0, 0.0, grid, -1.0
            tot += b - a
            nc += 1
        ncand[r] = nc
        if nc < 2:  # nothing to choose between
            continue
        # each sample's place in the box, accumulated into its candidate (layers are disjoint:
        # the candidate is the last one starting at or before the sample; counted without
        # branches, which at 256 samples a box cost more than the arithmetic)
        for k in range(m):
            x = float(obj[r, k])
            ja = -1
            for j in range(nc):
                ja += st[j, 0] <= x  # False for NaN
            # (no branch on the sample either: one outside every candidate updates row kmax)
            ja = ja if ((ja >= 0) & (x <= st[max(ja, 0), 1])) else kmax
            rr, cc = k // grid, k % grid
            st[ja, 4] = min(st[ja, 4], rr)
            st[ja, 5] = max(st[ja, 5], rr)
            st[ja, 6] += rr
            st[ja, 7] = min(st[ja, 7], cc)
            st[ja, 8] = max(st[ja, 8], cc)
        for j in range(nc):
            st[j, 6] /= st[j, 3]
            tol = tol_m + tol_rel * st[j, 1]
            sp = 0
            for t in range(below.shape[1]):
                if below[r, t] >= st[j, 0] - tol and below[r, t] <= st[j, 1] + tol:
                    sp += 1
            st[j, 9] = sp
        # what lies `offset` px outside the box's top, left and right edges
        x1, y1, x2, y2 = boxes[r, 0], boxes[r, 1], boxes[r, 2], boxes[r, 3]
        sides = 0
        for sd in range(3):
            fin3[sd] = 0.0
            for t in range(grid):
                tt = (t + 0.5) / grid
                if sd == 0:
                    u, v = int(x1 + (x2 - x1) * tt), int(y1 - offset)
                elif sd == 1:
                    u, v = int(x1 - offset), int(y1 + (y2 - y1) * tt)
                else:
                    u, v = int(x2 - 1 + offset), int(y1 + (y2 - y1) * tt)
                ring[sd, t] = _ring_value(depth, rfac, rise, height, floor_m, floor_rel, u, v)
                if ring[sd, t] == ring[sd, t]:
                    fin3[sd] += 1.0
            if fin3[sd] > 0:
                sides += 1
        tot = max(tot, 1.0)
        on_floor, above, cut, transp, fext = flags[r, 0], flags[r, 1], flags[r, 2], flags[r, 3], flags[r, 4]
        of = on_floor and r_floor[r] == r_floor[r]
        best = 0
        best_s = -np.inf
        for j in range(nc):
            lo, hi, med, cnt = st[j, 0], st[j, 1], st[j, 2], st[j, 3]
            for q in range(nf):
                f[j, q] = 0.0
            f[j, 0] = cnt / (grid * grid)
            f[j, 1] = cnt / tot
            lr = np.log(max(med, 1e-3) / r_floor[r]) if of else 0.0
            f[j, 2] = lr
            f[j, 3] = 1.0 if (of and hi <= bound[r]) else 0.0
            f[j, 4] = abs(lr)
            f[j, 5] = st[j, 4] / g1
            f[j, 6] = st[j, 5] / g1
            f[j, 7] = st[j, 6] / g1
            f[j, 8] = (st[j, 8] - st[j, 7] + 1) / grid
            f[j, 9] = st[j, 9] / grid
            f[j, 10] = 1.0 if (lo <= hi_c[r] and hi >= lo_c[r]) else 0.0
            f[j, 11] = 1.0 if j == nc - 1 else 0.0
            f[j, 12] = 1.0 if j == 0 else 0.0
            f[j, 13] = np.log(max(med, 0.1))
            f[j, 14] = f[j, 1] if above else 0.0
            f[j, 15] = lr if transp else 0.0
            f[j, 16] = f[j, 6] if fext else 0.0
            f[j, 17] = 1.0 if med > 10.0 else 0.0
            f[j, 18] = f[j, 12] if cut else 0.0
            f[j, 19] = lr if fext else 0.0
            f[j, 20] = f[j, 1] if (on_floor and not bound[r] < np.inf) else 0.0
            tol = tol_m + tol_rel * hi
            mx = f[j, 9]
            for sd in range(3):
                cc = 0
                for t in range(grid):
                    x = ring[sd, t]
                    if x >= lo - tol and x <= hi + tol:
                        cc += 1
                f[j, 21 + sd] = cc / max(fin3[sd], 1.0)
                mx = max(mx, f[j, 21 + sd])
            f[j, 24] = mx
            clean = 1.0 if mx < 0.1 else 0.0
            f[j, 25] = clean
            f[j, 26] = clean * f[j, 1]
            f[j, 27] = f[j, 10] * mx
            f[j, 28] = clean if fext else 0.0
            f[j, 29] = clean if transp else 0.0
            f[j, 30] = clean * sides / 3.0
            sc = 0.0
            for q in range(nf):
                sc += f[j, q] * weights[q]
            if sc > best_s:
                best_s = sc
                best = j
            if keep_feats:
                for q in range(nf):
                    feats[r, j, q] = f[j, q]
        sel = best if force < 0 else (force if force < nc else -1)
        if sel >= 0 and f[sel, 10] == 0.0:  # the chosen candidate is not the rules' layer: switch
            new_lo[r], new_hi[r] = st[sel, 0], st[sel, 1]
    return new_lo, new_hi, ncand


if HAVE_NUMBA:
    _ring_value = numba.njit(cache=True, nogil=True, inline="always")(_ring_value)
    _score_layers_nb = numba.njit(cache=True, nogil=True)(_score_layers_py)


def score_layers(obj_samples: np.ndarray, below: np.ndarray, depth_m: np.ndarray, rfac: np.ndarray,
                 rise: np.ndarray, height: float, boxes: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 bound: np.ndarray, r_floor: np.ndarray, flags: np.ndarray, weights: np.ndarray, grid: int,
                 tol_m: float, tol_rel: float, floor_m: float, floor_rel: float, ring_offset_px: float = 3.0,
                 kmax: int = 10, want_features: bool = False, force: int | None = None,
                 active: np.ndarray | None = None, backend: str = "auto",
                 sorted_samples: np.ndarray | None = None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The learned layer choice: every depth layer of a box's non-floor grid samples
    (`obj_samples`, N x grid^2; the `kmax` largest of two or more samples) is a candidate,
    described by LAYER_FEATURES and scored linearly with `weights` (fitted to the squared
    position error on the training seeds' synthetic frames). The features: its share of the
    box; its place in the box (rows, columns); its range against the floor contact
    (`r_floor`, the contact bound `bound`); whether it continues past the box, i.e. what
    share of the samples `ring_offset_px` outside the box's top, left and right edges (read
    here from `depth_m`, `rfac`, `rise`, floor-height ones dropped as in `contact_samples`)
    and below it (`below`) lies in its range (the box outlines the object, so background and
    occluders continue past it, the object does not); whether it is the rules' layer [lo, hi];
    and the box's flags (N, 5 bool: on the floor, above the horizon, cut by the image border,
    transparent class, floor-extended class).

    Returns, where a row has two or more candidates and the best-scoring one is not the
    rules' layer, its [lo, hi] (NaN elsewhere), the candidate count per row and, with
    want_features, the (N, kmax, F) features (zero past a row's count, and in rows with fewer
    than two candidates) the fit reads. force: take candidate `force` (range
    order) instead of the best-scoring one where a row has it (the fit's probe of what each
    candidate costs). active: the rows to score (None: all; the others get no candidates).
    backend: "auto" (numba when installed), "numba" or "python" (the same code uncompiled,
    slow; the same numbers, tests). sorted_samples: `np.sort(obj_samples, axis=1)` when the
    caller has it (saves the sort)."""
    if backend not in ("auto", "numba", "python"):
        raise DepthLayerError(f"layer scoring: backend must be 'auto', 'numba' or 'python', got {backend!r}")
    n = len(obj_samples)
    w = np.ascontiguousarray(weights, np.float64)
    if w.shape != (N_LAYER_FEATURES,):
        raise DepthLayerError(f"layer scoring: need {N_LAYER_FEATURES} weights, got shape {w.shape}")
    feats = np.zeros((n if want_features else 0, kmax, N_LAYER_FEATURES))
    obj = np.ascontiguousarray(obj_samples)  # float32 as read: sorted faster, compared exactly
    act = np.ones(n, np.bool_) if active is None else np.ascontiguousarray(active, np.bool_)
    srt = np.sort(obj, axis=1) if sorted_samples is None else np.ascontiguousarray(sorted_samples, obj.dtype)
    args = (obj, srt, np.ascontiguousarray(below, np.float64),
            np.ascontiguousarray(depth_m, np.float32), np.ascontiguousarray(rfac, np.float32),
            np.ascontiguousarray(rise, np.float32), np.float32(height), np.float32(floor_m), np.float32(floor_rel),
            np.ascontiguousarray(boxes, np.float64), float(ring_offset_px), np.asarray(lo, np.float64),
            np.asarray(hi, np.float64), np.asarray(bound, np.float64), np.asarray(r_floor, np.float64),
            np.ascontiguousarray(flags, np.bool_), act, w, int(grid), float(tol_m), float(tol_rel), int(kmax), feats,
            -1 if force is None else int(force))
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        if not HAVE_NUMBA:
            raise DepthLayerError("layer scoring: backend 'numba' asked for but numba is not installed")
        new_lo, new_hi, nc = _score_layers_nb(*args)
    else:
        new_lo, new_hi, nc = _score_layers_py(*args)
    return new_lo, new_hi, nc, (feats if want_features else None)


def _support_trace_py(depth, rfac, rise, height, us, v0, active, below, obj, flat, floor_m, floor_rel, tol_m,
                      tol_rel, min_height_m, drop_m, rise_m, gap_px, max_px):  # pragma: no cover - compiled
    """`support_below` row by row (compiled by numba when installed, else run as Python;
    the same float32 range and height arithmetic as `contact_samples`)."""
    h, w = depth.shape
    n, g = us.shape
    m = obj.shape[1]
    sup = np.zeros((n, g), np.bool_)
    zs = np.zeros(g)
    rs = np.zeros(g)
    for i in range(n):
        if not active[i]:
            continue
        va = v0[i]
        if va < 0 or va >= h:
            continue
        for c in range(g):
            u = us[i, c]
            r0 = depth[va, u] * rfac[va, u]
            if not r0 == r0:
                continue
            z0 = height + r0 * rise[va, u]
            if z0 < min_height_m + floor_rel * r0:  # not clearly above the floor (nor floor)
                continue
            if va + 1 < h:
                # an upright surface at this range would be drop_m lower `p` rows down: where
                # the pixel there is on it (about the same range) and that low, it is one (the
                # common case, told without following every row)
                dz = r0 * (rise[va, u] - rise[va + 1, u])
                if dz > 0 and drop_m < dz * max_px:
                    p = int(drop_m / dz) + 2
                    if va + p < h:
                        rp = depth[va + p, u] * rfac[va + p, u]
                        if (abs(rp - r0) <= tol_m + tol_rel * r0
                                and height + rp * rise[va + p, u] < z0 - drop_m):
                            continue
            zmin = z0
            prev = r0
            gaps = 0
            edge = False
            flat_top = False
            v = va + 1
            while v < h and v <= va + max_px:
                r = depth[v, u] * rfac[v, u]
                if not r == r:  # no return: a short hole is skipped, a longer one leaves it unknown
                    gaps += 1
                    if gaps > gap_px:
                        break
                    v += 1
                    continue
                gaps = 0
                if r > prev + tol_m + tol_rel * prev:  # what lies past it is farther: its front edge
                    edge = True
                    break
                z = height + r * rise[v, u]
                if r < prev - tol_m - tol_rel * prev or abs(z) < floor_m + floor_rel * r:
                    break  # hidden by something nearer, or it meets the floor
                zmin = min(zmin, z)
                if z0 - zmin > drop_m:  # it goes down toward the floor: upright, standing in front
                    break
                prev = r
                if r0 - r > (z0 - zmin) + drop_m:  # its range fell by more than its height did
                    flat_top = True
                    break
                v += 1
            # it ends in a front edge a little below the box (within drop_m of its height there,
            # above the floor), or its range fell by more than its height did and by more than
            # drop_m (a horizontal top seen from above)
            if z0 - zmin <= drop_m and (edge or flat_top):
                sup[i, c] = True
        # something stands on it: two or more of the box's non-floor samples within the layer
        # tolerance of the support's range rise more than rise_m above its height
        ns = 0
        for c in range(g):
            if sup[i, c]:
                u = us[i, c]
                r0 = depth[va, u] * rfac[va, u]
                rs[ns] = float(below[i, c])
                zs[ns] = float(height + r0 * rise[va, u])
                ns += 1
        if ns == 0:
            continue
        r_s = np.median(rs[:ns])
        z_s = np.median(zs[:ns])
        tol = tol_m + tol_rel * r_s
        on_it = 0
        for k in range(m):
            x = obj[i, k]
            f = flat[i, k]
            if abs(x - r_s) <= tol and height + x * rise[f // w, f % w] > z_s + rise_m:  # False for NaN
                on_it += 1
        if on_it < 2:
            for c in range(g):
                sup[i, c] = False
    return sup


if HAVE_NUMBA:
    _support_trace_nb = numba.njit(cache=True, nogil=True)(_support_trace_py)


def support_below(depth_m: np.ndarray, rfac: np.ndarray, rise: np.ndarray, height: float, us: np.ndarray,
                  v0: np.ndarray, active: np.ndarray, below: np.ndarray, obj_samples: np.ndarray, flat: np.ndarray,
                  floor_m: float, floor_rel: float, tol_m: float, tol_rel: float, min_height_m: float,
                  drop_m: float, rise_m: float, gap_px: int, max_px: int, backend: str = "auto") -> np.ndarray:
    """Which samples of the row below each box (`below` (N, G): their horizontal ranges,
    NaN = none or floor; columns `us` (N, G), row `v0` (N,)) are a SUPPORT the boxed object
    stands on (a desk, table or shelf top) rather than something standing in front of it
    (N, G bool).

    Each sample's column is followed down the image from `v0`, pixel by pixel, while its
    surface continues (range steps within tol_m + tol_rel * range; holes of up to `gap_px`
    rows skipped). An occluder standing in front of the object is upright and stands on the
    floor: followed down, it goes down toward the floor, so its height falls more than
    `drop_m` below where it crossed the box's edge: not a support (told at once where the
    pixel an upright surface would reach that depth at is on it: about the same range and
    that low). A support is a top clearly
    above the floor (at least `min_height_m`, plus floor_rel * range) that does not go down:
    within `drop_m` of its height at the edge it ends in a front edge (the range jumps
    FARTHER: what is seen past a desk's edge is the floor or the room behind; a few
    centimetres of upright face before it are the edge's thickness, or the object's base
    blurred into it by the sensor), or after `max_px` rows its range has fallen by more than
    its height did plus `drop_m` (a roughly horizontal surface seen from above). A long hole,
    something nearer hiding it, or reaching the floor leave it not a support.

    And something must stand on it: at least two of the box's non-floor grid samples
    (`obj_samples` (N, M), their flat pixel indices `flat`) lie within the layer tolerance
    of the support's range (the median of its samples') and more than `rise_m` above its
    height (their median). A box holding only the top itself (a table top in front, filling
    its lower part) keeps it: that is still something in front of the object.

    Only the `active` rows are followed (the others are all False). Floor-standing objects
    (the simulator's) have floor, or an upright occluder, below them. backend: "auto" (numba
    when installed), "numba" or "python" (the same code uncompiled; the same results, tests)."""
    if backend not in ("auto", "numba", "python"):
        raise DepthLayerError(f"support test: backend must be 'auto', 'numba' or 'python', got {backend!r}")
    args = (np.ascontiguousarray(depth_m, np.float32), np.ascontiguousarray(rfac, np.float32),
            np.ascontiguousarray(rise, np.float32), np.float32(height), np.ascontiguousarray(us, np.int64),
            np.ascontiguousarray(v0, np.int64), np.ascontiguousarray(active, np.bool_),
            np.ascontiguousarray(below, np.float32), np.ascontiguousarray(obj_samples, np.float32),
            np.ascontiguousarray(flat, np.int64), np.float32(floor_m), np.float32(floor_rel), np.float32(tol_m),
            np.float32(tol_rel), np.float32(min_height_m), np.float32(drop_m), np.float32(rise_m), int(gap_px),
            int(max_px))
    if backend == "numba" or (backend == "auto" and HAVE_NUMBA):
        if not HAVE_NUMBA:
            raise DepthLayerError("support test: backend 'numba' asked for but numba is not installed")
        return _support_trace_nb(*args)
    return _support_trace_py(*args)
