"""SLAM map comparison (Chien's thesis compares gmapping / Hector / Cartographer / Karto maps by RMSE).

The other map is resampled onto the ground truth's grid (nearest cell, through both maps' origins
and resolutions, optionally after a rigid fit), then:
- RMSE in metres of the distance from each ground-truth occupied cell to the nearest occupied cell
  of the other map (a distance transform of the other map), and the same the other way round;
- IoU of the occupied cells and of the free cells;
- a difference image: black both occupied, red only ground truth, blue only the other map,
  white both free, grey otherwise (unknown in either).
The rigid fit is a brute-force search over small shifts and rotations scored by the mean
(truncated) distance, refined by point-to-point ICP on occupied cells.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage
from scipy.spatial import cKDTree

from maps.errors import MapError
from maps.grid import OccupancyGrid


@dataclass(frozen=True)
class CompareOptions:
    """rigid: fit a rigid transform before measuring. max_shift (m) and max_rotation (deg): search
    range of the brute-force stage; rotation_step (deg); icp_iterations; occupied_threshold (0-100)."""

    rigid: bool = False
    max_shift: float = 0.5
    max_rotation: float = 4.0
    rotation_step: float = 1.0
    icp_iterations: int = 30
    occupied_threshold: int = 50


@dataclass(frozen=True)
class MapComparison:
    rmse_gt_to_other: float  # m
    rmse_other_to_gt: float  # m
    occupied_iou: float
    free_iou: float
    transform: tuple[float, float, float]  # (dx m, dy m, dyaw rad) applied to the other map
    gt_occupied: int
    other_occupied: int
    aligned: OccupancyGrid  # the other map on the ground truth's grid

    @property
    def rmse(self) -> float:
        """Symmetric RMSE (m): the root of the mean of both directions' squared distances."""
        return float(np.sqrt((self.rmse_gt_to_other**2 + self.rmse_other_to_gt**2) / 2))

    def as_dict(self) -> dict[str, float | int | list[float]]:
        return {
            "rmse_gt_to_other_m": self.rmse_gt_to_other,
            "rmse_other_to_gt_m": self.rmse_other_to_gt,
            "rmse_m": self.rmse,
            "occupied_iou": self.occupied_iou,
            "free_iou": self.free_iou,
            "transform": list(self.transform),
            "gt_occupied_cells": self.gt_occupied,
            "other_occupied_cells": self.other_occupied,
        }


def _rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def resample_to(src: OccupancyGrid, ref: OccupancyGrid, transform: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> OccupancyGrid:
    """`src` on `ref`'s grid: each ref cell takes the src cell under its centre after mapping
    src by `transform` (p_ref = R p_src + t); unknown (-1) where src has no cell."""
    x, y = ref.cell_centres()
    dx, dy, yaw = transform
    r = _rot(-yaw)
    px, py = x - dx, y - dy
    sx, sy = r[0, 0] * px + r[0, 1] * py, r[1, 0] * px + r[1, 1] * py
    data = src.lookup(src.data.astype(np.int16), sx, sy, -1).astype(np.int8)
    return ref.with_data(data)


def _occupied_points(g: OccupancyGrid, thr: int) -> np.ndarray:
    rows, cols = np.nonzero(g.data >= thr)
    x, y = g.cell_to_world(rows, cols)
    return np.stack([x, y], axis=1)


def rigid_fit(gt: OccupancyGrid, other: OccupancyGrid, options: CompareOptions = CompareOptions()) -> tuple[float, float, float]:  # noqa: B008
    """(dx, dy, dyaw) that best lays the other map's occupied cells onto the ground truth's."""
    thr = options.occupied_threshold
    gt_occ = gt.data >= thr
    pts = _occupied_points(other, thr)
    if len(pts) == 0 or not gt_occ.any():
        raise MapError("rigid fit: a map has no occupied cells to align")
    dist = ndimage.distance_transform_edt(~gt_occ, sampling=gt.resolution)
    cap = max(options.max_shift, 3 * gt.resolution)
    if len(pts) > 4000:  # a fixed subsample keeps the search fast and deterministic
        pts_s = pts[np.random.default_rng(0).choice(len(pts), 4000, replace=False)]
    else:
        pts_s = pts
    centre = pts.mean(axis=0)

    def score(dx: float, dy: float, yaw: float, p: np.ndarray) -> float:
        q = (p - centre) @ _rot(yaw).T + centre + [dx, dy]
        d = gt.lookup(dist, q[:, 0], q[:, 1], cap)
        return float(np.minimum(d, cap).mean())

    yaws = np.deg2rad(np.arange(-options.max_rotation, options.max_rotation + 1e-9, options.rotation_step)) \
        if options.max_rotation > 0 else np.array([0.0])
    # coarse-to-fine: a grid of at most 21 x 21 shifts, then one cell steps around the best
    coarse = max(gt.resolution, options.max_shift / 10)
    best = (np.inf, 0.0, 0.0, 0.0)
    for yaw in yaws:
        for dx in np.arange(-options.max_shift, options.max_shift + coarse / 2, coarse):
            for dy in np.arange(-options.max_shift, options.max_shift + coarse / 2, coarse):
                sc = score(dx, dy, yaw, pts_s)
                if sc < best[0] - 1e-12:
                    best = (sc, dx, dy, yaw)
    if coarse > gt.resolution:
        _, bx, by, yaw = best
        fine = np.arange(-coarse, coarse + gt.resolution / 2, gt.resolution)
        for dx in bx + fine:
            for dy in by + fine:
                sc = score(dx, dy, yaw, pts_s)
                if sc < best[0] - 1e-12:
                    best = (sc, dx, dy, yaw)
    # ICP refinement in the full form q = R p + T
    _, dx, dy, yaw = best
    gpts = _occupied_points(gt, thr)
    tree = cKDTree(gpts)
    R = _rot(yaw)
    T = centre - R @ centre + np.array([dx, dy])
    for _ in range(options.icp_iterations):
        q = pts_s @ R.T + T
        d, idx = tree.query(q)
        keep = d < max(3 * gt.resolution, 2 * float(np.median(d)))
        if keep.sum() < 3:
            break
        a, b = q[keep], gpts[idx[keep]]
        ma, mb = a.mean(axis=0), b.mean(axis=0)
        u, _, vt = np.linalg.svd((a - ma).T @ (b - mb))
        dr = vt.T @ u.T
        if np.linalg.det(dr) < 0:
            vt[-1] *= -1
            dr = vt.T @ u.T
        dt = mb - dr @ ma
        R, T = dr @ R, dr @ T + dt
        if np.hypot(*dt) < 1e-6 and abs(np.arctan2(dr[1, 0], dr[0, 0])) < 1e-8:
            break
    # keep the refinement only if it does not make the truncated mean distance worse
    def full_score(R_: np.ndarray, T_: np.ndarray) -> float:
        q = pts_s @ R_.T + T_
        return float(np.minimum(gt.lookup(dist, q[:, 0], q[:, 1], cap), cap).mean())

    R0 = _rot(best[3])
    T0 = centre - R0 @ centre + np.array([best[1], best[2]])
    if full_score(R, T) > full_score(R0, T0) + 1e-12:
        R, T = R0, T0
    return float(T[0]), float(T[1]), float(np.arctan2(R[1, 0], R[0, 0]))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def _rmse_to(mask_from: np.ndarray, mask_to: np.ndarray, res: float) -> float:
    if not mask_from.any():
        return 0.0
    if not mask_to.any():
        return float("inf")
    d = ndimage.distance_transform_edt(~mask_to, sampling=res)
    return float(np.sqrt(np.mean(d[mask_from] ** 2)))


def compare_maps(gt: OccupancyGrid, other: OccupancyGrid, options: CompareOptions = CompareOptions()) -> MapComparison:  # noqa: B008
    thr = options.occupied_threshold
    transform = rigid_fit(gt, other, options) if options.rigid else (0.0, 0.0, 0.0)
    aligned = resample_to(other, gt, transform)
    a_occ, b_occ = gt.data >= thr, aligned.data >= thr
    a_free, b_free = (gt.data >= 0) & (gt.data < thr), (aligned.data >= 0) & (aligned.data < thr)
    return MapComparison(
        rmse_gt_to_other=_rmse_to(a_occ, b_occ, gt.resolution),
        rmse_other_to_gt=_rmse_to(b_occ, a_occ, gt.resolution),
        occupied_iou=_iou(a_occ, b_occ),
        free_iou=_iou(a_free, b_free),
        transform=transform,
        gt_occupied=int(a_occ.sum()),
        other_occupied=int(b_occ.sum()),
        aligned=aligned,
    )


def difference_image(gt: OccupancyGrid, aligned: OccupancyGrid, occupied_threshold: int = 50) -> np.ndarray:
    """RGB uint8, first row = top = highest y (as the map images)."""
    if gt.data.shape != aligned.data.shape:
        raise MapError(f"difference image: shapes differ {gt.data.shape} vs {aligned.data.shape}; resample first")
    a, b = gt.data, aligned.data
    a_occ, b_occ = a >= occupied_threshold, b >= occupied_threshold
    a_free, b_free = (a >= 0) & ~a_occ, (b >= 0) & ~b_occ
    img = np.full(a.shape + (3,), 160, np.uint8)
    img[a_free & b_free] = (255, 255, 255)
    img[a_occ & ~b_occ] = (220, 30, 30)
    img[b_occ & ~a_occ] = (30, 60, 220)
    img[a_occ & b_occ] = (0, 0, 0)
    return np.flipud(img).copy()


def write_difference_png(path: str | Path, gt: OccupancyGrid, aligned: OccupancyGrid) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(difference_image(gt, aligned)).save(path)
    return path
