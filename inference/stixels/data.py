"""Stixel training data from the store's stixel labels, with seed 002's band-shift augmentation.

A labelled stripe says where its nearest obstacle meets the floor (row y, full resolution).
The network always sees a band of h_max - h_min rows; shifting that band to [h', h' + H) for
any h' with h' <= y < h' + H gives another sample with target y - h' + h_min, so one labelled
stripe yields many samples at different heights (the paper's 100 images -> 115,500 stixels).
Images are kept halved in memory (uint8), and a batch is cut from them on the fly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from inference.stixels.model import StixelConfig, StixelError, halve


@dataclass
class StixelData:
    """Halved frames (n, H/2, W/2, 3) uint8 and labels (n, S) float rows (NaN = free)."""

    images: np.ndarray
    labels: np.ndarray
    image_ids: list[int]
    config: StixelConfig

    def __len__(self) -> int:
        return len(self.images)

    def labelled_stripes(self) -> tuple[np.ndarray, np.ndarray]:
        """(image index, stripe index) of every stripe with an obstacle row."""
        return np.nonzero(np.isfinite(self.labels))

    def canonical(self) -> tuple[np.ndarray, np.ndarray]:
        """(image index, stripe index) of stripes whose label lies in the default band: the
        evaluation set (seed 002 evaluates on the fixed detection zone)."""
        cfg = self.config
        with np.errstate(invalid="ignore"):
            ok = (self.labels >= cfg.h_min) & (self.labels < cfg.h_max)
        return np.nonzero(ok)

    def batch(self, img_idx: np.ndarray, stripe_idx: np.ndarray, tops: np.ndarray) -> torch.Tensor:
        """Stripes (B, 3, rows, cols) for bands starting at full-res rows `tops` (even); cols
        is the stripe plus the config's context on each side (as `frame_to_stripes`)."""
        cfg = self.config
        rows, cols = cfg.input_size
        step, ctx = cfg.stripe_width // 2, cfg.context_cols // 2
        r = (np.asarray(tops) // 2)[:, None] + np.arange(rows)[None, :]  # (B, rows)
        c = (np.asarray(stripe_idx) * step - ctx)[:, None] + np.arange(cols)[None, :]  # (B, cols)
        c = np.clip(c, 0, self.images.shape[2] - 1)  # the context window repeats the image edge
        x = self.images[np.asarray(img_idx)[:, None, None], r[:, :, None], c[:, None, :]]  # (B, rows, cols, 3)
        t = torch.from_numpy(x).permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)
        return t.contiguous(memory_format=torch.channels_last)

    def bands(self, img_idx: np.ndarray, tops: np.ndarray) -> torch.Tensor:
        """Whole halved bands (B, 3, rows, W/2) starting at full-res rows `tops` (even) of
        images `img_idx`: the "band" frame encoder's input (as `band_tensor(half_band(...))`)."""
        from inference.stixels.model import band_tensor

        rows = self.config.input_size[0]
        r = (np.asarray(tops) // 2)[:, None] + np.arange(rows)[None, :]
        return band_tensor(self.images[np.asarray(img_idx)[:, None], r])

    def targets(self, img_idx: np.ndarray, stripe_idx: np.ndarray, tops: np.ndarray) -> torch.Tensor:
        """Target rows in canonical band coordinates (y - top + h_min); NaN where the label is
        free or outside the shifted band."""
        cfg = self.config
        y = self.labels[img_idx, stripe_idx] - np.asarray(tops) + cfg.h_min
        with np.errstate(invalid="ignore"):
            y = np.where((y >= cfg.h_min) & (y < cfg.h_max), y, np.nan)
        return torch.from_numpy(y.astype(np.float32))

    def sample_shifted(self, n: int, rng: np.random.Generator, bottom_weight: float = 1.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n random (image, stripe, band top) with the label inside the shifted band.

        bottom_weight: relative sampling weight of stripes whose obstacle covers the image's
        bottom row (label H - 1, the contact below the image). Such a stripe has one band
        position only (the band must end at the image bottom), and its lower face can look
        like floor, so it can be drawn more often; 1 = every labelled stripe alike."""
        cfg = self.config
        ii, ss = self.labelled_stripes()
        if len(ii) == 0:
            raise StixelError("no labelled obstacle stripes to train on")
        if bottom_weight != 1.0:
            w = np.where(self.labels[ii, ss] >= cfg.image_height - 1, bottom_weight, 1.0)
            pick = rng.choice(len(ii), n, p=w / w.sum())
        else:
            pick = rng.integers(0, len(ii), n)
        ii, ss = ii[pick], ss[pick]
        y = self.labels[ii, ss]
        h = cfg.band_height
        # even tops (the halved image has whole rows) with top <= y < top + h
        lo = np.ceil(np.clip(np.floor(y) - h + 1, 0, cfg.image_height - h) / 2)
        hi = np.floor(np.clip(np.floor(y), 0, cfg.image_height - h) / 2)
        tops = (2 * (lo + np.floor(rng.random(n) * (hi - lo + 1)))).astype(np.int64)
        return ii, ss, tops


def sample_frames(data: StixelData, n_frames: int, rng: np.random.Generator, bottom_weight: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(image, stripe, band top) of every stripe of `n_frames` frames, frame by frame with the
    stripes in order (the batch a `frame_context` model needs: its context vector summarises
    one frame's band). Each frame's band is shifted once, for all its stripes: an anchor stripe
    is drawn as `StixelData.sample_shifted` draws one (so frames come as often, and bands at the
    heights, the per-stripe sampler gives) and the band is placed for it; the frame's other
    stripes get targets where their label falls in that band (`StixelData.targets`)."""
    s = data.config.n_stripes
    ai, _, at = data.sample_shifted(n_frames, rng, bottom_weight)
    return np.repeat(ai, s), np.tile(np.arange(s), n_frames), np.repeat(at, s)


def floor_only(data: StixelData, img_idx: np.ndarray, stripe_idx: np.ndarray, tops: np.ndarray) -> np.ndarray:
    """Which (image, stripe, band top) bands hold floor only (what `sample_free` draws): a free
    stripe, or the band placed below the obstacle's foot."""
    y = data.labels[img_idx, stripe_idx]
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(y) | (y < np.asarray(tops))


def sample_free(data: StixelData, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n random (image, stripe, band top) whose band holds no obstacle foot: free stripes at
    any height, and labelled stripes with the band placed below the foot (floor only)."""
    cfg = data.config
    h = cfg.band_height
    ii = rng.integers(0, len(data), n)
    ss = rng.integers(0, cfg.n_stripes, n)
    y = data.labels[ii, ss]
    lo = np.where(np.isfinite(y), np.floor(np.nan_to_num(y)) + 1, 0)
    hi = np.full(n, cfg.image_height - h, float)
    lo2 = np.ceil(lo / 2)
    hi2 = np.floor(hi / 2)
    ok = lo2 <= hi2  # a band below the foot must still fit in the image
    tops = (2 * (lo2 + np.floor(rng.random(n) * (hi2 - lo2 + 1)))).astype(np.int64)
    return ii[ok], ss[ok], tops[ok]


def load_stixel_data(
    store,
    image_ids: Sequence[int],
    config: StixelConfig,
    source: str = "human",
    progress: Callable[[int, int], None] | None = None,
) -> StixelData:
    """Halved RGB and label rows of `image_ids` (images without labels from `source` are
    skipped). Labels whose stripe width differs from the config are refused."""
    imgs, labels, kept = [], [], []
    s = config.n_stripes
    for k, iid in enumerate(image_ids):
        rows = store.stixels(iid, source=source)
        if rows is None:
            continue
        meta = store.stixel_rows(iid, source=source)
        if meta and meta[0]["stripe_width"] != config.stripe_width:
            raise StixelError(
                f"image {iid}: stixels have {meta[0]['stripe_width']}-px stripes, the model uses {config.stripe_width}"
            )
        rgb = store.load_rgb(iid)
        if rgb.shape[:2] != (config.image_height, config.image_width):
            raise StixelError(
                f"image {iid} is {rgb.shape[1]}x{rgb.shape[0]}, the model expects {config.image_width}x{config.image_height}"
            )
        lab = np.full(s, np.nan, np.float32)
        for j, r in enumerate(rows[:s]):
            if r is not None:
                lab[j] = r
        imgs.append(halve(rgb))
        labels.append(lab)
        kept.append(int(iid))
        if progress is not None:
            progress(k + 1, len(image_ids))
    h, w = config.image_height // 2, config.image_width // 2
    return StixelData(
        np.stack(imgs) if imgs else np.zeros((0, h, w, 3), np.uint8),
        np.stack(labels) if labels else np.zeros((0, s), np.float32),
        kept, config,
    )


def data_from_arrays(frames: Sequence[np.ndarray], labels: Sequence[Sequence[float | None]], config: StixelConfig) -> StixelData:
    """StixelData from in-memory frames and per-stripe rows (None = free); for tests and sims."""
    s = config.n_stripes
    lab = np.full((len(frames), s), np.nan, np.float32)
    for i, rows in enumerate(labels):
        for j, r in enumerate(list(rows)[:s]):
            if r is not None and np.isfinite(r):
                lab[i, j] = r
    return StixelData(np.stack([halve(f) for f in frames]), lab, list(range(len(frames))), config)
