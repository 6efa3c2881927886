"""The learned second look at every depth layer of a box (`score_layers`, LAYER_FEATURES):
fixed rules cannot tell a background layer inside a far floor contact, or an occluder
filling most of the box, from the object; a linear score over each layer's share, place,
range against the contact and continuation past the box's edges can. The weights live in
inference.distance (LAYER_SCORER_WEIGHTS), refit by `hazardnav experiment distance-fit`.
"""

from __future__ import annotations

import numpy as np

from inference.depth_layers.backend import HAVE_NUMBA, DepthLayerError

if HAVE_NUMBA:
    import numba

# The learned layer scorer's features, one row per candidate layer (`score_layers`); the
# weights live in inference.distance (LAYER_SCORER_WEIGHTS) and are refit by
# app.experiments.distance_fit.fit_layer_scorer.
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
