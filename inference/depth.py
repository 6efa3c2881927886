"""Depth images as metres with an explicit "no return" (NaN).

Sensors and files disagree on units (RealSense and our store: uint16 millimetres; TUM: uint16
at 5000 per metre; simulators and ROS 32FC1: float metres) and on how a missing return looks
(0, NaN, or a saturated far value). Everything downstream (distance, stixel points, maps) reads
one form: float32 metres, NaN where the sensor said nothing usable.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from labeling.errors import HazardnavError

try:  # numba is optional at run time: the conversion falls back to a numpy table lookup
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None  # type: ignore[assignment]  # callers check `numba is not None`


class DepthError(HazardnavError):
    """A depth image or file could not be read as depth."""


@dataclass(frozen=True)
class DepthRange:
    """Trusted sensor range in metres; readings outside it are "no return".

    Defaults are a RealSense D435i's useful range (0.2-10 m)."""

    min_m: float = 0.2
    max_m: float = 10.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.min_m < self.max_m):
            raise DepthError(f"depth range min_m={self.min_m} max_m={self.max_m}: need 0 <= min < max")


def to_metres(
    depth: np.ndarray, scale: float = 1000.0, valid: DepthRange | None = None
) -> np.ndarray:
    """Depth (H, W) to float32 metres with NaN = no return.

    Integer images are raw sensor units, `scale` units per metre (1000 = millimetres); float
    images are taken as metres already, whatever `scale` says. 0, NaN, inf and values outside
    `valid` become NaN.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise DepthError(f"depth image must be 2-D (H, W), got shape {d.shape}")
    if not (scale > 0):
        raise DepthError(f"depth scale must be > 0 units per metre, got {scale}")
    rng = valid or DepthRange()
    if d.dtype == np.uint16:  # the common case (every frame of a robot's stream)
        if numba is not None:  # one pass, no table: a quarter of numpy's lookup at 640x480
            return _uint16_metres_nb(np.ascontiguousarray(d), np.float32(1.0 / scale), np.float32(rng.min_m),
                                     np.float32(rng.max_m))
        return _uint16_table(float(scale), rng.min_m, rng.max_m).take(d)
    if np.issubdtype(d.dtype, np.integer):
        m = d.astype(np.float32) * np.float32(1.0 / scale)
    elif np.issubdtype(d.dtype, np.floating):
        m = d.astype(np.float32, copy=True)
    else:
        raise DepthError(f"depth image dtype {d.dtype} is neither integer units nor float metres")
    with np.errstate(invalid="ignore"):
        bad = ~((m >= rng.min_m) & (m <= rng.max_m))  # NaN compares False -> bad
    m[bad] = np.nan
    return m


@lru_cache(maxsize=8)
def _uint16_table(scale: float, min_m: float, max_m: float) -> np.ndarray:
    """Metres (NaN = no return) for every possible uint16 reading."""
    m = np.arange(65536, dtype=np.float32) * np.float32(1.0 / scale)
    m[~((m >= min_m) & (m <= max_m))] = np.nan
    m.setflags(write=False)
    return m


def _uint16_metres(d: np.ndarray, inv: np.float32, min_m: np.float32, max_m: np.float32
                   ) -> np.ndarray:  # pragma: no cover - compiled by numba
    """`_uint16_table(...).take(d)` pixel by pixel: the same float32 product and the same
    float32 comparisons (numpy compares a float32 array with a Python float in float32), so
    the same bits (tested over all 65536 readings)."""
    out = np.empty(d.shape, np.float32)
    f = d.ravel()
    o = out.ravel()
    for i in range(f.size):
        m = np.float32(f[i]) * inv
        o[i] = m if (m >= min_m and m <= max_m) else np.float32(np.nan)
    return out


_uint16_metres_nb = numba.njit(cache=True, nogil=True)(_uint16_metres) if numba is not None else None


def valid_mask(depth_m: np.ndarray) -> np.ndarray:
    """True where a metres image (from `to_metres`) holds a usable return."""
    return np.isfinite(depth_m)


def from_metres(depth_m: np.ndarray, scale: float = 1000.0) -> np.ndarray:
    """Metres (NaN = no return) to uint16 sensor units, 0 = no return; what the store keeps."""
    d = np.asarray(depth_m, dtype=np.float64) * scale
    out = np.zeros(d.shape, np.uint16)
    ok = np.isfinite(d) & (d > 0)
    out[ok] = np.clip(np.round(d[ok]), 1, 65535).astype(np.uint16)
    return out


def read_depth_png(
    path: str | Path, scale: float = 1000.0, valid: DepthRange | None = None
) -> np.ndarray:
    """A 16-bit depth PNG (or 32-bit float TIFF/EXR OpenCV can read) as metres."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise DepthError(f"{p}: depth file not found")
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DepthError(f"{p}: not an image OpenCV can read")
    if raw.ndim != 2:
        raise DepthError(f"{p}: depth must have one channel, got shape {raw.shape}")
    if raw.dtype == np.uint8:
        raise DepthError(f"{p}: 8-bit image; depth needs 16-bit units or float metres")
    return to_metres(raw, scale=scale, valid=valid)
