"""Stixel training data from the store's stixel labels, with Macias-Garcia et al.'s band-shift augmentation.

A labelled stripe says where its nearest obstacle meets the floor (row y, full resolution).
The network always sees a band of h_max - h_min rows; shifting that band to [h', h' + H) for
any h' with h' <= y < h' + H gives another sample with target y - h' + h_min, so one labelled
stripe yields many samples at different heights (the paper's 100 images -> 115,500 stixels).
Images are kept halved in memory (uint8), and a batch is cut from them on the fly. A
depth-input model (`StixelConfig.depth_input`) gets its depth channel computed per image on the
full frame (before any band is cut, so every band shift reads the values inference reads
there), halved and stored as a fourth uint8 channel of the same array.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from inference.camera import CameraMount, Intrinsics, recorded_mount
from inference.stixels.model import StixelConfig, StixelError, depth_feature, halve, halve_feature


@dataclass
class StixelData:
    """Halved frames (n, H/2, W/2, C) uint8 and labels (n, S) float rows (NaN = free). C is 3
    (RGB) plus the config's `depth_input` channels (`StixelConfig.in_channels`)."""

    images: np.ndarray
    labels: np.ndarray
    image_ids: list[int]
    config: StixelConfig

    def __len__(self) -> int:
        return len(self.images)

    def labelled_stripes(self) -> tuple[np.ndarray, np.ndarray]:
        """(image index, stripe index) of every stripe with an obstacle row."""
        images, stripes = np.nonzero(np.isfinite(self.labels))
        return images, stripes

    def batch(self, img_idx: np.ndarray, stripe_idx: np.ndarray, tops: np.ndarray) -> torch.Tensor:
        """Stripes (B, C, rows, cols) for bands starting at full-res rows `tops` (even); cols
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
        """Whole halved bands (B, C, rows, W/2) starting at full-res rows `tops` (even) of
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


def mount_from_meta(meta: dict | None, where: str) -> CameraMount:
    """The camera mount an image's meta records (`inference.camera.recorded_mount`); no
    default, since a guessed mount gives a wrong floor."""
    src = recorded_mount(meta)
    if not src:
        raise StixelError(f"{where} has no camera mount in its meta (camera_mount or mount)")
    try:
        return CameraMount.from_dict(src, need_height=True)
    except ValueError as e:
        raise StixelError(f"{where}: {e}") from None


def sensor_depth_m(raw: np.ndarray, scale: float = 1000.0) -> np.ndarray:
    """A sensor depth image (integer units, `scale` per metre) as the metres a depth-input
    model reads: only 0 is "no return" (NaN), and the sensor's range is not applied. Training
    (through the store) and the live robot both convert with this one function: a model fed
    other values than it learned from (e.g. beyond-range returns dropped) reads them wrong."""
    d = np.asarray(raw)
    m = d.astype(np.float32) / np.float32(scale)
    m[d == 0] = np.nan
    return m


def depth_view(store, image_id: int, config: StixelConfig) -> tuple[np.ndarray, CameraMount | None, Intrinsics | None]:
    """(depth in metres with NaN = no return, mount, intrinsics) of a stored image, what a
    depth-input model needs beside the RGB; mount and intrinsics only for "floor_ratio".
    An image without them is refused by id: the model cannot run on it."""
    from inference.intrinsics_io import IntrinsicsError, from_store

    iid = int(image_id)
    img = store.images.get(iid)
    raw = store.images.load_depth(iid)
    depth = None if raw is None else sensor_depth_m(raw, float(img.get("depth_scale") or 1000.0))
    if depth is None:
        raise StixelError(f"image {iid} has no depth image; the stixel model has depth_input {config.depth_input!r}")
    if config.depth_input != "floor_ratio":
        return depth, None, None
    mount = mount_from_meta(img.get("meta"), f"image {iid}")
    try:
        intr = from_store(img.get("intrinsics"), f"image {iid} intrinsics")
    except IntrinsicsError as e:
        raise StixelError(str(e)) from None
    return depth, mount, intr


def half_frame(rgb: np.ndarray, config: StixelConfig, depth: np.ndarray | None = None,
               mount: CameraMount | None = None, intrinsics: Intrinsics | None = None) -> np.ndarray:
    """A whole frame halved, (H/2, W/2, C) uint8: the RGB, then the depth channel of a
    depth-input config computed on the full frame."""
    half = halve(rgb)
    if config.depth_input == "none":
        return half
    if depth is None:
        raise StixelError(f"depth_input {config.depth_input!r} needs the frame's depth image")
    return np.concatenate([half, halve_feature(depth_feature(depth, config, mount, intrinsics))], axis=2)


def load_stixel_data(
    store,
    image_ids: Sequence[int],
    config: StixelConfig,
    source: str = "human",
    progress: Callable[[int, int], None] | None = None,
    mount_jitter: tuple[float, float] | None = None,
    seed: int = 0,
    mount_offset: tuple[float, float] | None = None,
) -> StixelData:
    """Halved RGB (and depth channel, for a depth-input config) and label rows of `image_ids`
    (images without labels from `source` are skipped). Labels whose stripe width differs from
    the config are refused, and so, for a depth-input config, is a labelled image without depth
    (or, for "floor_ratio", without a camera mount or intrinsics), by id.

    mount_jitter (training data only): (height m, pitch rad) half-ranges of a uniform error
    added to each image's recorded mount before its "floor_ratio" channel is computed (one
    draw per image, from `seed`). The simulator's mounts are exact and its floors flat, so a
    model trained on them can key on the ratio being exactly 1; a robot's mount calibration is
    off by centimetres and the body pitches while driving, which shifts the whole floor's ratio
    by a few percent. Drawing the error teaches the shape of the ratio (flat on the floor,
    falling up a face), not its value. Labels do not change: the scene is the same.

    mount_offset: (height m, pitch rad) added to every image's recorded mount: how a model
    fares when the mount it is given is that far off (`hazardnav stixels eval --mount-offset`)."""
    imgs, labels, kept = [], [], []
    s = config.n_stripes
    jitter = None
    if mount_jitter is not None and config.depth_input == "floor_ratio" and any(mount_jitter):
        from dataclasses import replace

        dh, dp = (float(v) for v in mount_jitter)
        if dh < 0 or dp < 0:
            raise StixelError(f"mount_jitter half-ranges must be >= 0, got {mount_jitter}")
        rng = np.random.default_rng(seed)

        def jitter(m: CameraMount) -> CameraMount:
            a, b = rng.uniform(-1.0, 1.0, 2)
            return replace(m, height=max(0.05, m.height + dh * a), pitch=m.pitch + dp * b)
    for k, iid in enumerate(image_ids):
        rows = store.stixels.of_image(iid, source=source)
        if rows is None:
            continue
        meta = store.stixels.stripes(iid, source=source)
        if meta and meta[0]["stripe_width"] != config.stripe_width:
            raise StixelError(
                f"image {iid}: stixels have {meta[0]['stripe_width']}-px stripes, the model uses {config.stripe_width}"
            )
        rgb = store.images.load_rgb(iid)
        if rgb.shape[:2] != (config.image_height, config.image_width):
            raise StixelError(
                f"image {iid} is {rgb.shape[1]}x{rgb.shape[0]}, the model expects {config.image_width}x{config.image_height}"
            )
        lab = np.full(s, np.nan, np.float32)
        for j, r in enumerate(rows[:s]):
            if r is not None:
                lab[j] = r
        if config.depth_input == "none":
            imgs.append(halve(rgb))
        else:
            depth, mount, intr = depth_view(store, iid, config)
            if jitter is not None and mount is not None:  # no mount: half_frame refuses it
                mount = jitter(mount)
            if mount_offset is not None and mount is not None:
                from dataclasses import replace as _replace

                mount = _replace(mount, height=max(0.05, mount.height + float(mount_offset[0])),
                                 pitch=mount.pitch + float(mount_offset[1]))
            if depth.shape != rgb.shape[:2]:
                raise StixelError(f"image {iid}: depth is {depth.shape[1]}x{depth.shape[0]}, RGB {rgb.shape[1]}x{rgb.shape[0]}")
            imgs.append(half_frame(rgb, config, depth, mount, intr))
        labels.append(lab)
        kept.append(int(iid))
        if progress is not None:
            progress(k + 1, len(image_ids))
    h, w = config.image_height // 2, config.image_width // 2
    return StixelData(
        np.stack(imgs) if imgs else np.zeros((0, h, w, config.in_channels), np.uint8),
        np.stack(labels) if labels else np.zeros((0, s), np.float32),
        kept, config,
    )


def data_from_arrays(frames: Sequence[np.ndarray], labels: Sequence[Sequence[float | None]], config: StixelConfig,
                     depths: Sequence[np.ndarray] | None = None, mounts: Sequence[CameraMount] | None = None,
                     intrinsics: Intrinsics | None = None) -> StixelData:
    """StixelData from in-memory frames and per-stripe rows (None = free); for tests and sims.
    A depth-input config needs `depths` (metres) and, for "floor_ratio", one mount per frame
    and the intrinsics."""
    s = config.n_stripes
    lab = np.full((len(frames), s), np.nan, np.float32)
    for i, rows in enumerate(labels):
        for j, r in enumerate(list(rows)[:s]):
            if r is not None and np.isfinite(r):
                lab[i, j] = r
    if config.depth_input == "none":
        halves = [halve(f) for f in frames]
    else:
        if depths is None or len(depths) != len(frames):
            raise StixelError(f"depth_input {config.depth_input!r}: give one depth image per frame")
        ms = list(mounts) if mounts is not None else [None] * len(frames)
        halves = [half_frame(f, config, d, m, intrinsics) for f, d, m in zip(frames, depths, ms, strict=True)]
    return StixelData(np.stack(halves), lab, list(range(len(frames))), config)
