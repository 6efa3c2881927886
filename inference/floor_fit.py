"""The camera mount (height above the floor, pitch down) measured from one depth frame.

Every distance reading that falls back to the floor (glass, a box's contact row) and every
map position depends on the camera's height and pitch. The simulator knows them; a real robot
often does not, or its URDF is wrong by a few degrees. A depth frame that sees some floor fixes
both: the floor is a plane, and its normal and offset in the optical frame are the mount.

Method: RANSAC over points back-projected from the lower half of the image (the floor is
below the horizon for any usual pitch), each plane through three pixels near one another (a
floor seen under a wall may hold a tenth of the returns: three random points are all floor
once in a thousand draws, three neighbours as often as the first one is), keeping only planes
that can be a floor seen from above (normal within 60 degrees of the optical "up", the camera
above it, at most `max_height_m`). A desk top is a horizontal plane too, so a parallel plane
at least 10 cm lower with a quarter of the support wins. Then a least-squares refit on a band
of 3 robust sigmas, weighted as depth noise grows (with range squared): the RANSAC band takes
in the foot of every wall, which would tilt the plane. The mount model has no roll: the roll is
reported so a user can see when the camera is tilted sideways and the fitted pitch means less.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from inference.camera import CameraMount, Intrinsics, backproject
from labeling.errors import HazardnavError


class FloorFitError(HazardnavError):
    """The frame shows no floor plane to measure the mount from."""


BELOW_M = 0.10  # a return this far below the plane is "below the floor": the plane is not the floor


@dataclass(frozen=True)
class FloorFit:
    """A fitted mount and how well the floor supports it (`rms_m` over `inliers` points).

    How sure the fit is (inference/mount_check.py judges these): `share`, the plane's inliers
    over the returns sampled from the lower half of the frame; `extent_m`, the (across, ahead)
    size in metres of the floor patch (5th to 95th percentile of its points in the base frame);
    `below_share`, the returns more than 10 cm below the plane -- nothing real lies under the
    floor, so a plane with returns below it is a table or a shelf."""

    mount: CameraMount
    roll_deg: float
    inliers: int
    rms_m: float
    share: float = 1.0
    extent_m: tuple[float, float] = (0.0, 0.0)
    below_share: float = 0.0
    normal: tuple[float, float, float] = (0.0, -1.0, 0.0)  # the floor's up, in the optical frame

    def to_dict(self) -> dict:
        return {"height_m": round(self.mount.height, 4), "pitch_deg": round(float(np.degrees(self.mount.pitch)), 3),
                "roll_deg": round(self.roll_deg, 3), "inliers": self.inliers, "rms_m": round(self.rms_m, 5),
                "inlier_share": round(self.share, 4),
                "extent_m": [round(self.extent_m[0], 3), round(self.extent_m[1], 3)],
                "below_share": round(self.below_share, 4)}


def _plane(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Unit normal n and offset d (n . x = d) through three points, oriented "up" (n_y < 0)."""
    n = np.cross(p[1] - p[0], p[2] - p[0])
    norm = np.linalg.norm(n)
    if norm < 1e-9:
        return None
    n = n / norm
    if n[1] > 0:
        n = -n
    return n, float(n @ p[0])


def _refit(pts: np.ndarray, wts: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
    """Weighted least-squares plane (weights: inverse noise variance), normal oriented up."""
    w = np.ones(len(pts)) if wts is None else wts
    c = (pts * w[:, None]).sum(0) / w.sum()
    _, _, vt = np.linalg.svd((pts - c) * np.sqrt(w)[:, None], full_matrices=False)
    n = vt[2] if vt[2][1] < 0 else -vt[2]
    d = float(n @ c)
    return n, d, float(np.sqrt(np.mean((pts @ n - d) ** 2)))


def fit_floor(depth_m: np.ndarray, intr: Intrinsics, *, tol_m: float = 0.02, iterations: int = 300,
              min_points: int = 500, max_samples: int = 20000, max_height_m: float = 3.0,
              seed: int = 0) -> FloorFit:
    """The camera mount from the floor seen in `depth_m` (float metres, NaN = no return).

    Deterministic for a given `seed`. Refuses (FloorFitError) a frame without a floor: too few
    returns below the horizon, or no floor-like plane with `min_points` inliers."""
    h, w = depth_m.shape
    if (w, h) != (intr.width, intr.height):
        raise FloorFitError(f"depth is {w}x{h}, the intrinsics are for {intr.width}x{intr.height}")
    v, u = np.mgrid[h // 2:h, 0:w]
    z = depth_m[h // 2:, :]
    ok = np.isfinite(z) & (z > 0)
    if ok.sum() < min_points:
        raise FloorFitError(f"only {int(ok.sum())} depth returns in the lower half of the frame "
                            f"(need {min_points}) to find the floor")
    grid = backproject(intr, u.astype(float), v.astype(float), np.where(ok, z, np.nan)).reshape(-1, 3)
    valid = np.flatnonzero(ok.ravel())
    rng = np.random.default_rng(seed)
    pts = grid[valid if len(valid) <= max_samples else rng.choice(valid, max_samples, replace=False)]
    # a point's tolerance grows with the square of its range, as a structured-light or stereo
    # camera's depth noise does
    tol = tol_m * np.maximum(1.0, (pts[:, 2] / 2.0) ** 2)
    triples = _local_triples(ok, rng, iterations)
    n, d, cnt = _ransac(pts, tol, (grid[t] for t in triples), None, max_height_m)
    if cnt < min_points:
        raise FloorFitError(f"the best floor plane has {cnt} supporting points (need {min_points})"
                            if cnt else "no floor-like plane (facing up, below the camera) in the lower half of the frame")
    n, d, inl, rms = _settle(pts, tol, n, d)
    # a desk top is a floor-like plane too: look for a parallel one below (10 cm down at least,
    # so the floor's own noise is not a second plane) with a twentieth of the support -- a
    # floor seen past a kitchen table may be a thin strip at the bottom of the frame
    while True:
        need = max(min_points // 2, len(inl) // 20)
        is_below = pts @ n - d < -BELOW_M
        below = pts[is_below]
        if len(below) < need:
            break
        sub = rng.integers(0, len(below), (iterations, 3))
        n2, d2, cnt2 = _ransac(below, tol[is_below], (below[t] for t in sub), n, max_height_m)
        if cnt2 < need:
            break
        n, d, inl, rms = _settle(pts, tol, n2, d2)
    height = -d
    # n is the base frame's up axis in optical coordinates: (sin roll, -cos pitch cos roll, -sin pitch cos roll)
    pitch = float(np.arctan2(-n[2], -n[1]))
    roll = float(np.degrees(np.arcsin(np.clip(n[0], -1.0, 1.0))))
    mount = CameraMount(height=float(height), pitch=pitch)
    base = mount.optical_to_base(inl)
    lo, hi = np.percentile(base[:, :2], [5, 95], axis=0)
    extent = (float(hi[1] - lo[1]), float(hi[0] - lo[0]))  # (across = base y, ahead = base x)
    below_share = float(np.count_nonzero(pts @ n - d < -BELOW_M)) / len(pts)
    return FloorFit(mount, roll, int(len(inl)), rms, share=len(inl) / len(pts), extent_m=extent,
                    below_share=below_share, normal=(float(n[0]), float(n[1]), float(n[2])))


def _local_triples(ok: np.ndarray, rng: np.random.Generator, n: int, radius: int = 48) -> list[np.ndarray]:
    """`n` triples of valid pixels (flat indices into `ok`) lying within `radius` px of each
    other. A floor seen under a wall or furniture may hold a tenth of the returns; three
    points drawn anywhere are then all floor once in a thousand draws, three neighbours
    about as often as the first one is."""
    h, w = ok.shape
    valid = np.flatnonzero(ok.ravel())
    first = rng.choice(valid, n)
    out = []
    for a in first:
        va, ua = divmod(int(a), w)
        dv = rng.integers(-radius, radius + 1, 2)
        du = rng.integers(-radius, radius + 1, 2)
        vv, uu = va + dv, ua + du
        if np.all((vv >= 0) & (vv < h) & (uu >= 0) & (uu < w)) and ok[vv, uu].all():
            out.append(np.array([a, vv[0] * w + uu[0], vv[1] * w + uu[1]]))
    return out


def _ransac(pts: np.ndarray, tol: np.ndarray, triples: Iterable[np.ndarray], like: np.ndarray | None,
            max_height_m: float) -> tuple[np.ndarray, float, int]:
    """The floor-like plane with most inliers among the planes through `triples`: within
    60 deg of optical up (-y), the camera above it (d < 0) by at most `max_height_m`; with
    `like`, also within 3 deg of that normal."""
    best: tuple[np.ndarray, float, int] = (np.array([0.0, -1.0, 0.0]), 0.0, 0)
    for tri in triples:
        pl = _plane(tri)
        if pl is None:
            continue
        n, d = pl
        if n[1] > -0.5 or not (-max_height_m <= d < 0) or (like is not None and float(n @ like) < np.cos(np.radians(3))):
            continue
        cnt = int(np.count_nonzero(np.abs(pts @ n - d) < tol))
        if cnt > best[2]:
            best = (n, d, cnt)
    return best


def _settle(pts: np.ndarray, tol: np.ndarray, n: np.ndarray, d: float
            ) -> tuple[np.ndarray, float, np.ndarray, float]:
    """Least-squares refit on the plane's inliers, then on a band of 3 robust sigmas (the
    median absolute residual, range-scaled like `tol`): the RANSAC band is wide enough to take
    in the foot of every wall and cabinet, and they tilt a least-squares plane."""
    scale = tol / tol.min()
    band = tol
    for _ in range(4):
        sel = np.abs(pts @ n - d) < band
        inl = pts[sel]
        n, d, _rms = _refit(inl, 1.0 / scale[sel] ** 2)
        r = np.abs(inl @ n - d) / scale[sel]
        band = np.minimum(tol, np.maximum(3.0 * 1.4826 * float(np.median(r)), 0.002) * scale)
    sel = np.abs(pts @ n - d) < band
    inl = pts[sel]
    return n, d, inl, float(np.sqrt(np.mean((inl @ n - d) ** 2)))
