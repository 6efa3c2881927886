"""Stixels to 3D floor-obstacle points for the map (Macias-Garcia et al.'s 3D recovery).

A stixel (u, v) marks where an obstacle meets the floor. Its depth is the median of a small
neighbourhood just above v (the obstacle's foot; below v is floor), back-projected through
K^-1 and carried to the base and map frames. Where that neighbourhood has no valid depth (glass,
dropouts), the floor plane through the camera's height and pitch gives the point instead, and
`method` says which.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from inference.camera import CameraMount, Intrinsics, Pose2D, backproject, floor_points


@dataclass
class StixelPoints:
    """Per stixel: points (K, 3) in optical, base and map frames (map = base when no pose)."""

    u: np.ndarray
    v: np.ndarray
    optical: np.ndarray
    base: np.ndarray
    map: np.ndarray
    method: np.ndarray  # "depth" | "floor_plane" | "none"


def stixel_points(
    u: np.ndarray,
    v: np.ndarray,
    depth_m: np.ndarray,
    intr: Intrinsics,
    mount: CameraMount,
    pose: Pose2D | None = None,
    half_width: int = 3,
    rows_above: int = 6,
    min_valid: int = 3,
) -> StixelPoints:
    """3D points for stixels at columns u, rows v (NaN rows = free stripes, skipped)."""
    u = np.asarray(u, float).ravel()
    v = np.asarray(v, float).ravel()
    keep = np.isfinite(u) & np.isfinite(v)
    u, v = u[keep], v[keep]
    h, w = depth_m.shape
    du = np.arange(-half_width, half_width + 1)
    dv = np.arange(-rows_above, 0)
    cols = np.clip(np.round(u).astype(int)[:, None] + du[None, :], 0, w - 1)  # (K, 2hw+1)
    rows = np.clip(np.round(v).astype(int)[:, None] + dv[None, :], 0, h - 1)  # (K, rows_above)
    # (K, window) even for K = 0: a frame whose every stripe is free has no points
    win = depth_m[rows[:, :, None], cols[:, None, :]].reshape(len(u), len(dv) * len(du))
    n_valid = np.isfinite(win).sum(axis=1)
    z = np.full(len(u), np.nan)
    ok = n_valid >= min_valid
    if ok.any():
        z[ok] = np.nanmedian(win[ok], axis=1)
    opt = backproject(intr, u, v, z)
    fp = floor_points(intr, mount, u, v)
    use_floor = ~ok & np.isfinite(fp[:, 2])
    opt[use_floor] = fp[use_floor]
    method = np.where(ok, "depth", np.where(use_floor, "floor_plane", "none")).astype(object)
    base = mount.optical_to_base(opt)
    mp = pose.base_to_map(base) if pose is not None else base.copy()
    return StixelPoints(u, v, opt, base, mp, method)
