"""The camera geometry one frame's boxes are read with: the checked inputs (`Frame`), the
per-pixel factors that turn optical depth into horizontal range and height (cached per
camera, since intrinsics and mount rarely change between frames), and the regular sample
grids over a box. Range, not optical depth, is what every later stage compares: with a
pitched camera the optical depth of an upright surface changes from its top to its bottom,
its range does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from inference.camera import CameraMount, Intrinsics, pixel_rays
from inference.distance.common import Classes, DistanceError


@dataclass
class Frame:
    """One frame's checked inputs: boxes (N, 4) clipped to the image, their classes, the
    depth (float32 metres, NaN = no return), the camera, and which boxes still lie inside
    the image once clipped."""

    boxes: np.ndarray
    cls: Classes
    depth: np.ndarray
    intr: Intrinsics
    mount: CameraMount
    inside: np.ndarray

    @property
    def n(self) -> int:
        return len(self.boxes)


def read_frame(boxes: np.ndarray, classes: Sequence[str], depth_m: np.ndarray, intr: Intrinsics,
               mount: CameraMount) -> Frame:
    """The inputs checked (DistanceError says what is wrong) and put in the stages' form."""
    d = np.asarray(depth_m, dtype=np.float32)
    if d.ndim != 2 or d.shape != (intr.height, intr.width):
        raise DistanceError(
            f"depth image shape {d.shape} does not match intrinsics {intr.height}x{intr.width}"
        )
    b = check_boxes(boxes, intr.width, intr.height)
    if len(classes) != len(b):
        raise DistanceError(f"{len(b)} boxes but {len(classes)} class names")
    inside = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])  # empty once clipped: outside the image
    return Frame(b, Classes(classes), d, intr, mount, inside)


def check_boxes(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """The boxes as an (N, 4) float array clipped to the image (a copy: the caller's array is
    left as it was); NaN, infinite or empty boxes are refused."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 4) if np.size(boxes) else np.zeros((0, 4))
    if not np.isfinite(b).all():
        raise DistanceError("boxes contain NaN or infinite coordinates")
    bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DistanceError(f"box {i} {b[i].tolist()} is empty (need x1 < x2 and y1 < y2)")
    xs, ys = b[:, 0::2], b[:, 1::2]  # views
    # (np.minimum / np.maximum: np.clip's wrapper costs more than the work at 100 boxes)
    np.minimum(np.maximum(xs, 0, out=xs), width, out=xs)
    np.minimum(np.maximum(ys, 0, out=ys), height, out=ys)
    return b


@lru_cache(maxsize=8)
def range_factor(intr: Intrinsics, mount: CameraMount) -> np.ndarray:
    """Per pixel, horizontal range per metre of optical depth (H, W) float32; cached because a
    camera's intrinsics and mount rarely change between frames."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rb = pixel_rays(intr, u, v) @ mount.rotation_base_optical().T
    return np.hypot(rb[..., 0], rb[..., 1]).astype(np.float32)


@lru_cache(maxsize=8)
def rise_factor(intr: Intrinsics, mount: CameraMount) -> np.ndarray:
    """Per pixel, height change (base z) per metre of horizontal range along its ray (H, W)
    float32, so a sample's height above the floor is camera height + range * factor."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rb = pixel_rays(intr, u, v) @ mount.rotation_base_optical().T
    return (rb[..., 2] / np.maximum(np.hypot(rb[..., 0], rb[..., 1]), 1e-9)).astype(np.float32)


def sample_box_ranges(
    depth_m: np.ndarray,
    boxes: np.ndarray,
    intr: Intrinsics,
    mount: CameraMount,
    inner_fraction: float,
    grid: int,
    bottom: np.ndarray | None = None,
    bottom_fraction: float = 0.25,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal range from the camera (metres on the floor plane) of a regular grid of depth
    samples over each box's inner region, (N, grid*grid), NaN where depth has no return; each
    inner region's area in pixels (to count distinct pixels when the grid oversamples); and
    each sample's flat pixel index (N, grid*grid). Rows where `bottom` is True are read in the
    bottom `bottom_fraction` of the box instead of the centred inner region."""
    h, w = depth_m.shape
    cx = 0.5 * (boxes[:, 0] + boxes[:, 2])
    cy = 0.5 * (boxes[:, 1] + boxes[:, 3])
    hw = 0.5 * inner_fraction * (boxes[:, 2] - boxes[:, 0])
    hh = 0.5 * inner_fraction * (boxes[:, 3] - boxes[:, 1])
    if bottom is not None and np.any(bottom):
        bh = 0.5 * bottom_fraction * (boxes[:, 3] - boxes[:, 1])
        cy = np.where(bottom, boxes[:, 3] - bh, cy)
        hh = np.where(bottom, bh, hh)
    us, vs, area = grid_pixels(cx, hw, cy, hh, grid, w, h)
    flat = (vs * w)[:, :, None] + us[:, None, :]  # (N, G rows, G cols) flat pixel indices
    rng = depth_m.ravel().take(flat) * range_factor(intr, mount).ravel().take(flat)
    return rng.reshape(len(boxes), grid * grid), area, flat.reshape(len(boxes), grid * grid)


def grid_pixels(cx: np.ndarray, hw: np.ndarray, cy: np.ndarray, hh: np.ndarray, grid: int, w: int, h: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Columns (N, grid) and rows (N, grid) of the sample grid centred at (cx, cy) with half
    sizes (hw, hh), clipped to the image, and each region's area in pixels."""
    t = (np.arange(grid) + 0.5) / grid  # cell centres in [0, 1]
    us = np.minimum(np.maximum(((cx - hw)[:, None] + (2 * hw)[:, None] * t).astype(np.intp), 0), w - 1)
    vs = np.minimum(np.maximum(((cy - hh)[:, None] + (2 * hh)[:, None] * t).astype(np.intp), 0), h - 1)
    return us, vs, np.maximum(2 * hw, 1.0) * np.maximum(2 * hh, 1.0)
