"""Telling the top an object stands on (a desk, a table, a shelf) from an occluder standing
in front of it (`support_below`): both continue below the box's lower edge, so the spill test
alone would hide every object on a desk; followed down the image, an occluder goes down to
the floor while a top stays at its height until its front edge.
"""

from __future__ import annotations

import numpy as np

from inference.depth_layers.backend import HAVE_NUMBA, DepthLayerError

if HAVE_NUMBA:
    import numba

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
