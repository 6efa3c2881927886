"""What the camera adds beyond geometry: texture tiles, vignette, glass reflections, sensor noise.

The rasteriser decides which surface each pixel sees; this module holds the image-side
ingredients the shading pass multiplies or adds on top, all built once per renderer and
deterministic in its seed: luminance texture tiles (indexed by `shapes.TEX_*`), a vignette,
diagonal specular streaks for glass, and banks of precomputed RGB/depth noise and dropout masks
so a frame pays an array slice instead of a random draw.
"""

from __future__ import annotations

import cv2
import numpy as np

TEX_SIZE = 64


def make_textures(seed: int = 0) -> np.ndarray:
    """(10, 64, 64) uint8 luminance tiles, 128 = unchanged; index = objects.TEX_*."""
    rng = np.random.default_rng(seed)
    s = TEX_SIZE
    yy, xx = np.mgrid[0:s, 0:s].astype(float)
    out = np.full((10, s, s), 128.0)

    def smooth(sigma: float) -> np.ndarray:
        n = rng.standard_normal((s, s))
        n = cv2.GaussianBlur(np.tile(n, (3, 3)), (0, 0), sigma)[s:2 * s, s:2 * s]
        return n / (n.std() + 1e-9)

    # 1 floor tiles: grout lines and a brightness per tile (2x2 tiles per texture)
    tiles = np.full((s, s), 128.0)
    h = s // 2
    for i in range(2):
        for j in range(2):
            tiles[i * h:(i + 1) * h, j * h:(j + 1) * h] += rng.uniform(-14, 14)
    tiles += 5 * smooth(1.5)
    tiles[(yy % h < 1.5) | (xx % h < 1.5)] = 80
    out[1] = tiles
    # 2 wood grain
    out[2] = 128 + 18 * np.sin(xx * 2 * np.pi / s * 6 + 3 * smooth(6.0)) + 6 * smooth(1.0)
    # 3 fabric weave
    out[3] = 128 + 10 * (((xx // 2) + (yy // 2)) % 2 - 0.5) + 8 * smooth(2.0)
    # 4 brushed metal: horizontal streaks
    streak = cv2.GaussianBlur(np.tile(rng.standard_normal((s, s)), (1, 3)), (0, 0), sigmaX=8,
                              sigmaY=0.5)[:, s:2 * s]
    out[4] = 128 + 14 * streak / (streak.std() + 1e-9)
    # 5 grooves (escalator steps, walkway belts)
    out[5] = 128 + 30 * np.where(xx % 8 < 3, -1.0, 0.4)
    # 6 speckle (terrazzo, carpet, leaves)
    out[6] = 128 + 16 * smooth(0.7) + 8 * smooth(4.0)
    # 7 cardboard: tape strip and fibres
    cb = 128 + 8 * smooth(3.0)
    cb[(yy > s * 0.45) & (yy < s * 0.55)] = 165
    out[7] = cb
    # 8 wall paint: low-frequency blotches
    out[8] = 128 + 7 * smooth(8.0) + 3 * smooth(1.0)
    # 9 checker (shirts)
    out[9] = 128 + 22 * (((xx // 16) + (yy // 16)) % 2 - 0.5)
    return np.clip(out, 0, 255).astype(np.uint8)


class NoiseBank:
    """Precomputed sensor noise so a frame pays a slice, not a random draw (deterministic)."""

    def __init__(self, h: int, w: int, seed: int = 0, n: int = 4) -> None:
        rng = np.random.default_rng(seed)
        self.n = n
        rgb = rng.normal(0.0, 4.0, (n, h, w, 3)).round()
        self.rgb_pos = np.clip(rgb, 0, 255).astype(np.uint8)
        self.rgb_neg = np.clip(-rgb, 0, 255).astype(np.uint8)
        self.depth = rng.standard_normal((n, h, w)).astype(np.float32)
        self.uniform = rng.random((n, h, w)).astype(np.float32)
        blob = rng.standard_normal((n, h // 8, w // 8)).astype(np.float32)
        self.blobs = np.stack([cv2.resize(cv2.GaussianBlur(b, (0, 0), 1.2), (w, h))
                               for b in blob])
        self._thr: dict = {}

    def _cached(self, key, make):
        if key not in self._thr:
            self._thr[key] = make()
        return self._thr[key]

    def edge_drop(self, j: int, p: float) -> np.ndarray:
        """uint8 mask (255 = drop) of pixels that lose their return when on a depth edge."""
        return self._cached(("edge", j, p), lambda: np.where(
            self.uniform[(j + 1) % self.n] < p, 255, 0).astype(np.uint8))

    def glass_drop(self, j: int, fraction: float) -> np.ndarray:
        return self._cached(("glass", j, fraction), lambda: np.where(
            self.blobs[j] > self.blob_thr(j, fraction), 255, 0).astype(np.uint8))

    def depth_scaled(self, j: int, k: float) -> np.ndarray:
        return self._cached(("depth", j, k), lambda: (self.depth[j] * k).astype(np.float32))

    def blob_thr(self, j: int, fraction: float) -> float:
        """Threshold above which `fraction` of blob bank j lies (glass dropout patches)."""
        key = (j, fraction)
        if key not in self._thr:
            self._thr[key] = float(np.quantile(self.blobs[j], 1 - fraction))
        return self._thr[key]


def vignette(h: int, w: int, strength: float = 0.25) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    v = 1.0 - strength * r2 / 2.0
    return (v * 255).clip(0, 255).astype(np.uint8)


def reflections(h: int, w: int) -> np.ndarray:
    """Diagonal specular streaks added on glass (offset per pane so panes differ)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    s = 0.5 + 0.5 * np.sin(yy * 0.021 + xx * 0.037) * np.sin(yy * 0.005 - xx * 0.009 + 1.0)
    v = (40.0 * s ** 6).astype(np.uint8)
    return np.repeat(v[..., None], 3, axis=2)
