"""Reading the near part of a chosen layer through the sensor's noise, which grows with
z^2: on the grid (`layer_near_part`: same-layer 3 x 3 means, a low percentile) and then
densely around the grid's pick (`refine_near_part`: every pixel of that cell, same-layer
5 x 5 means, the nearest). The distance is about the object's nearest point, and a low
percentile of raw samples at range is mostly noise; both readers exist in numpy and numba
with the same numbers.
"""

from __future__ import annotations

import numpy as np

from inference.depth_layers.backend import HAVE_NUMBA, DepthLayerError

if HAVE_NUMBA:
    import numba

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
