"""StixelNet (Macias-Garcia et al., "CNN Based Perception System for Collision Avoidance", after Levi et al., BMVC 2015): per vertical image stripe, a softmax over
N row bins for where the nearest floor obstacle stands.

A frame is cropped to the floor band rows [h_min, h_max), halved, and cut into vertical stripes
(default 32 stripes of 20 px at full resolution, 10 px after halving); every stripe of a frame
goes through the network in one batch. The network is Macias-Garcia et al.'s: two convolutional layers
(ReLU, max-pool, batch norm) then three fully connected layers with dropout after the first two.
The forward pass returns logits; softmax and decoding are in `predict_rows`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import torch
from torch import nn

from inference.camera import CameraMount, Intrinsics, floor_points
from labeling.errors import HazardnavError


class StixelError(HazardnavError):
    """Bad stixel settings, input frames or labels."""


READOUTS = ("bin", "pl")
FRAME_ENCODERS = ("stripes", "band")
BAND_POOL = 4  # the "band" frame encoder sees the halved band pooled this much (1/8 resolution)
BAND_FILTERS = (16, 32)
# optional depth channels appended to the RGB (`StixelConfig.depth_input`): name -> channels
DEPTH_INPUTS = {"none": 0, "floor_ratio": 1, "depth": 1}
FLOOR_RATIO_MAX = 2.0  # measured / floor-plane depth is clipped to [0, this]
DEPTH_MAX_M = 8.0  # "depth": clip(z, 0, this) / this


@dataclass(frozen=True)
class StixelConfig:
    """Geometry of the input and sizes of the network (all settings, Macias-Garcia et al.'s defaults).

    h_min, h_max: floor band rows at full resolution; stripe_width: full-resolution px per
    stripe; n_bins: output row bins; threshold: minimum probability of the best bin for an
    obstacle (Macias-Garcia et al. used P(k) > 0.30), else the stripe is free.
    readout: how a row is read from the softmax. "bin" is the issue's v = (h_max - h_min) / N k
    + h_min of the best bin k; "pl" is the natural inverse of the PL-loss: the loss models the
    row as lying between two adjacent bin centres with weights proportional to their
    probabilities, so the row is the probability-weighted mean of the best bin and its more
    probable neighbour (sub-bin rows). The free/obstacle decision is the same for both.
    conv: (filters, kernel) of the two conv layers; fc: widths of the two hidden FC layers.
    context_cols: full-resolution columns of image the network also sees on each side of its
    stripe (Levi et al.'s overlapping columns: the input window is wider than the output
    stride); the image edge is repeated where the window leaves the frame. Must be even (the
    input is halved). 0 = the stripe alone (Macias-Garcia et al., and every checkpoint saved before this
    setting existed: `load_checkpoint` reads a missing key as 0). The default 2 makes the
    halved window 12 columns, a multiple of the two 2x2 poolings: a 10-column window pools to
    2 columns and the stripe's last 2 halved columns (4 px at full resolution, where a narrow
    obstacle sets the stripe's row) reach the classifier only through a conv tap's edge.
    frame_context: width of an image-level context vector every stripe's classifier also sees
    (0 = off: the per-stripe network above, exactly). A stripe sees 20 px of the frame, so it
    cannot tell "the whole view is a stair face" (obstacle covering the bottom row) from
    "floor with an edge"; the frame does. Each stripe's conv map is averaged over its columns
    (a vertical profile: at which band heights it has edges), the profiles are averaged and
    max-pooled over the frame's stripes, projected by a linear layer + ReLU to this width and
    concatenated to every stripe's flattened conv features before FC1 (as a context-aware RoI
    detector adds an image-level feature to each RoI). Where the vector comes from is
    frame_encoder: "stripes" (the above: no extra convolution at inference, but a forward
    batch must be whole frames, each `n_stripes` consecutive stripes in order, so training
    batches are whole frames too) or "band" (a separate small conv net over the whole halved
    band pooled 4x, profiled over columns the same way; the stripes keep their per-stripe
    batches and every training sample gets the vector of its own frame at its own band shift).
    "band" exists because whole-frame batches train the per-stripe path badly (batch-norm
    statistics of two frames, 32 correlated samples each): see the stixels notes in docs/experiments.md.
    A checkpoint without the key has "stripes" (the first design's checkpoints).
    depth_input: an extra input channel from the aligned depth image, appended to the RGB
    (halved like it, the conv's input grows by one channel). "none" (the default, and every
    checkpoint saved before the setting existed) is the RGB model exactly. Why: colour alone
    cannot tell close floor texture (dark grout) from an obstacle face filling the view, and
    the robot has depth at inference. "floor_ratio": measured depth z over the depth the floor
    plane would have at that pixel given the camera mount (`floor_depth`), clipped to
    [0, FLOOR_RATIO_MAX]; ~1 on the floor, falling below 1 down an upright face; 0 where there
    is no return or the pixel's ray does not meet the floor. It is per pixel, computed on the
    full frame before band cutting, so a band-shifted training window reads the same values
    inference reads there. "depth": clip(z, 0, DEPTH_MAX_M) / DEPTH_MAX_M (0 = no return).
    A depth-input model needs the frame's depth image (metres), and for "floor_ratio" its
    camera mount and intrinsics, at every call (`predict_rows`).
    """

    image_width: int = 640
    image_height: int = 480
    h_min: int = 280
    h_max: int = 480
    stripe_width: int = 20
    n_bins: int = 50
    threshold: float = 0.3
    readout: str = "bin"
    conv: tuple[tuple[int, int], tuple[int, int]] = ((16, 3), (32, 3))
    fc: tuple[int, int] = (256, 128)
    dropout: float = 0.5
    context_cols: int = 2
    frame_context: int = 0
    frame_encoder: str = "band"
    depth_input: str = "none"

    def __post_init__(self) -> None:
        if not (0 <= self.h_min < self.h_max <= self.image_height):
            raise StixelError(
                f"band h_min={self.h_min}, h_max={self.h_max} must satisfy 0 <= h_min < h_max <= {self.image_height}"
            )
        if (self.h_max - self.h_min) % 2 or self.stripe_width % 2:
            raise StixelError("band height and stripe width must be even (the input is halved)")
        if self.image_width % self.stripe_width:
            raise StixelError(f"image width {self.image_width} is not a multiple of stripe width {self.stripe_width}")
        if self.n_bins < 2:
            raise StixelError(f"n_bins must be >= 2, got {self.n_bins}")
        if self.context_cols < 0 or self.context_cols % 2:
            raise StixelError(f"context_cols must be even and >= 0 (the input is halved), got {self.context_cols}")
        if self.frame_context < 0:
            raise StixelError(f"frame_context must be >= 0 (0 = off), got {self.frame_context}")
        if self.frame_encoder not in FRAME_ENCODERS:
            raise StixelError(f"frame_encoder must be one of {', '.join(FRAME_ENCODERS)}, got {self.frame_encoder!r}")
        if self.readout not in READOUTS:
            raise StixelError(f"readout must be one of {', '.join(READOUTS)}, got {self.readout!r}")
        if self.depth_input not in DEPTH_INPUTS:
            raise StixelError(f"depth_input must be one of {', '.join(DEPTH_INPUTS)}, got {self.depth_input!r}")

    @property
    def band_height(self) -> int:
        return self.h_max - self.h_min

    @property
    def n_stripes(self) -> int:
        return self.image_width // self.stripe_width

    @property
    def in_channels(self) -> int:
        """Input channels of a stripe: RGB plus the `depth_input` channels."""
        return 3 + DEPTH_INPUTS[self.depth_input]

    @property
    def input_size(self) -> tuple[int, int]:
        """(rows, cols) of one stripe's input window as the network sees it (halved): the
        stripe plus `context_cols` on each side."""
        return self.band_height // 2, (self.stripe_width + 2 * self.context_cols) // 2

    @property
    def frames_in_batch(self) -> bool:
        """Whether a forward batch must be whole frames (the "stripes" frame encoder)."""
        return bool(self.frame_context) and self.frame_encoder == "stripes"

    @property
    def uses_band(self) -> bool:
        """Whether the forward pass also takes the whole halved band (the "band" encoder)."""
        return bool(self.frame_context) and self.frame_encoder == "band"

    @property
    def bin_step(self) -> float:
        return self.band_height / self.n_bins

    def bin_rows(self) -> np.ndarray:
        """Row of each bin k at full resolution: v = (h_max - h_min) / N * k + h_min."""
        return self.h_min + self.bin_step * np.arange(self.n_bins)

    def stripe_centres(self) -> np.ndarray:
        """Column u of each stripe's centre: u = w s - w / 2 for s = 1..S."""
        w = self.stripe_width
        return w * np.arange(1, self.n_stripes + 1) - w / 2

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> StixelConfig:
        d = dict(d)
        if "conv" in d:
            d["conv"] = tuple(tuple(int(x) for x in c) for c in d["conv"])
        if "fc" in d:
            d["fc"] = tuple(int(x) for x in d["fc"])
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in known})


class StixelNet(nn.Module):
    """Two conv blocks (conv -> ReLU -> max-pool -> batch norm) and three FC layers; with
    `frame_context` > 0, FC1 also gets the frame's context vector (`frame_vector`)."""

    def __init__(self, config: StixelConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or StixelConfig()
        (f1, k1), (f2, k2) = cfg.conv
        self.features = nn.Sequential(
            nn.Conv2d(cfg.in_channels, f1, k1, padding=k1 // 2), nn.ReLU(inplace=True), nn.MaxPool2d(2), nn.BatchNorm2d(f1),
            nn.Conv2d(f1, f2, k2, padding=k2 // 2), nn.ReLU(inplace=True), nn.MaxPool2d(2), nn.BatchNorm2d(f2),
        )
        rows, cols = cfg.input_size
        flat = f2 * (rows // 4) * (cols // 4)
        h1, h2 = cfg.fc
        # off: no extra module, so the state_dict (and every output) is the per-stripe model's
        self.frame_proj: nn.Module | None = None
        self.band_encoder: nn.Module | None = None
        if cfg.frames_in_batch:
            self.frame_proj = nn.Sequential(nn.Linear(2 * f2 * (rows // 4), cfg.frame_context), nn.ReLU(inplace=True))
        elif cfg.uses_band:
            b1, b2 = BAND_FILTERS
            self.band_encoder = nn.Sequential(
                nn.AvgPool2d(BAND_POOL),
                nn.Conv2d(cfg.in_channels, b1, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(2),
                nn.Conv2d(b1, b2, 3, padding=1), nn.ReLU(inplace=True),
            )
            band_rows = rows // BAND_POOL // 2
            self.frame_proj = nn.Sequential(nn.Linear(2 * b2 * band_rows, cfg.frame_context), nn.ReLU(inplace=True))
        self.classifier = nn.Sequential(
            nn.Flatten(),
            nn.Linear(flat + cfg.frame_context, h1), nn.ReLU(inplace=True), nn.Dropout(cfg.dropout),
            nn.Linear(h1, h2), nn.ReLU(inplace=True), nn.Dropout(cfg.dropout),
            nn.Linear(h2, cfg.n_bins),
        )

    def forward(self, stripes: torch.Tensor, band: torch.Tensor | None = None) -> torch.Tensor:
        """Stripes (B, C, rows, cols) float -> logits (B, n_bins), C = `in_channels` (RGB,
        then any depth channel). With the "band" frame
        encoder, `band` is the halved band (n, C, rows, W/2) in the stripes' units: one per
        stripe (n = B, training: each sample's own frame and shift) or one per frame (B = n
        n_stripes, the frames' stripes in order)."""
        cfg = self.config
        rows, cols = cfg.input_size
        ch = cfg.in_channels
        if stripes.ndim != 4 or tuple(stripes.shape[1:]) != (ch, rows, cols):
            raise StixelError(f"stripes must be (B, {ch}, {rows}, {cols}), got {tuple(stripes.shape)}")
        fmap = self.features(stripes)
        if self.frame_proj is None:
            return self.classifier(fmap)
        b = stripes.shape[0]
        if self.band_encoder is None:
            v = self.frame_vector(fmap).repeat_interleave(cfg.n_stripes, dim=0)
        else:
            if band is None or band.ndim != 4 or tuple(band.shape[1:]) != (ch, rows, cfg.image_width // 2):
                got = None if band is None else tuple(band.shape)
                raise StixelError(f"the band frame encoder needs the halved band (n, {ch}, {rows}, {cfg.image_width // 2}), got {got}")
            v = self.band_vector(band)
            if len(v) != b:
                if len(v) * cfg.n_stripes != b:
                    raise StixelError(f"{len(v)} bands for {b} stripes: give one per stripe or one per frame of {cfg.n_stripes}")
                v = v.repeat_interleave(cfg.n_stripes, dim=0)
        return self.classifier(torch.cat([fmap.flatten(1), v], dim=1))

    def band_vector(self, band: torch.Tensor) -> torch.Tensor:
        """Halved bands (n, 3, rows, W/2) -> context vectors (n, frame_context): the band
        encoder's map, mean and max over its columns (a vertical profile), projected."""
        if self.band_encoder is None or self.frame_proj is None:
            raise StixelError("this stixel model has no band frame encoder")
        m = self.band_encoder(band)
        n, c, r, _ = m.shape
        return self.frame_proj(torch.cat([m.mean(dim=3).reshape(n, c * r), m.amax(dim=3).reshape(n, c * r)], dim=1))

    def frame_vector(self, fmap: torch.Tensor) -> torch.Tensor:
        """Conv maps (F * S, C, r, c) of F whole frames -> context vectors (F, frame_context):
        each stripe's map averaged over its columns (C x r vertical profile), mean and max of
        those over the frame's S stripes, projected. Order-free over the stripes: it says what
        the frame's band holds at each height, not where across."""
        if self.frame_proj is None:
            raise StixelError("this stixel model has no frame encoder")
        s = self.config.n_stripes
        b, c, r, _ = fmap.shape
        if b % s:
            raise StixelError(f"with the stripes frame encoder, a batch must be whole frames of {s} stripes, got {b} stripes")
        prof = fmap.mean(dim=3).reshape(b // s, s, c * r)
        return self.frame_proj(torch.cat([prof.mean(dim=1), prof.amax(dim=1)], dim=1))


def halve(rgb_band: np.ndarray) -> np.ndarray:
    """2x2 mean of an (H, W, 3) uint8 band: the paper's "resized at half" (OpenCV's area
    interpolation, which for an exact factor of 2 is that mean, ~15x faster than numpy)."""
    import cv2

    h, w = rgb_band.shape[:2]
    b = np.ascontiguousarray(rgb_band[: h - h % 2, : w - w % 2])
    return cv2.resize(b, (w // 2, h // 2), interpolation=cv2.INTER_AREA)


def band_to_stripes(half_band: np.ndarray, stripe_cols: int, context: int = 0) -> torch.Tensor:
    """Halved band (h, W, C) uint8 -> stripes (W / stripe_cols, C, h, stripe_cols + 2 context)
    in [-0.5, 0.5]: stripe s's window is columns [s stripe_cols - context, (s + 1) stripe_cols
    + context), the edge column repeated outside the band. C is 3 (RGB) or more (RGB then the
    `depth_input` channels, stored as uint8 like the colours)."""
    h, w, c = half_band.shape
    s = w // stripe_cols
    b = np.ascontiguousarray(half_band[:, : s * stripe_cols])
    if context:
        b = np.pad(b, ((0, 0), (context, context), (0, 0)), mode="edge")
    t = torch.from_numpy(b)
    if context:
        t = t.unfold(1, stripe_cols + 2 * context, stripe_cols).permute(1, 2, 0, 3)  # (s, 3, h, win)
    else:
        t = t.view(h, s, stripe_cols, c).permute(1, 3, 0, 2)
    return t.float().div_(255.0).sub_(0.5).contiguous()


def half_band(rgb: np.ndarray, config: StixelConfig, h_min: int | None = None) -> np.ndarray:
    """A full RGB frame (H, W, 3) uint8 -> its halved band (rows, W/2, 3) uint8 starting at
    full-resolution row `h_min` (default the config's band)."""
    cfg = config
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise StixelError(f"frame must be (H, W, 3) RGB, got shape {rgb.shape}")
    if rgb.shape[0] != cfg.image_height or rgb.shape[1] != cfg.image_width:
        raise StixelError(
            f"frame is {rgb.shape[1]}x{rgb.shape[0]}, the stixel model expects {cfg.image_width}x{cfg.image_height}"
        )
    top = cfg.h_min if h_min is None else int(h_min)
    return halve(rgb[top : top + cfg.band_height])


def band_tensor(half: np.ndarray) -> torch.Tensor:
    """Halved band(s) (..., rows, W/2, C) uint8 -> (n, C, rows, W/2) float in the stripes'
    units [-0.5, 0.5]: the "band" frame encoder's input."""
    t = torch.from_numpy(np.ascontiguousarray(half))
    if t.ndim == 3:
        t = t[None]
    return t.permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5).contiguous(memory_format=torch.channels_last)


@lru_cache(maxsize=8)
def floor_depth(intrinsics: Intrinsics, mount: CameraMount, top: int = 0, rows: int | None = None) -> np.ndarray:
    """Depth z (m, along the optical axis) the floor plane has at each pixel of image rows
    [top, top + rows), (rows, width) float32, NaN where the pixel's ray does not meet the floor
    (at or above the horizon): `inference.camera.floor_points` on the pixel grid (pixel (v, u)
    is image point (u, v), the renderer's and `backproject`'s convention). Cached per camera
    (read-only): a robot's camera does not move on it, and the grid costs more than a frame's
    division by it."""
    n = intrinsics.height - top if rows is None else rows
    v, u = np.mgrid[top : top + n, 0 : intrinsics.width]
    z = floor_points(intrinsics, mount, u.astype(float), v.astype(float))[..., 2].astype(np.float32)
    z.flags.writeable = False
    return z


def depth_feature(depth_m: np.ndarray, config: StixelConfig, mount: CameraMount | None = None,
                  intrinsics: Intrinsics | None = None, top: int = 0, rows: int | None = None) -> np.ndarray:
    """The `depth_input` channel of image rows [top, top + rows) (default: all), (rows, W)
    float32 in [0, 1] (the channel's full scale: floor_ratio / FLOOR_RATIO_MAX, or depth /
    DEPTH_MAX_M). `depth_m` is the whole (H, W) depth image in metres; 0, NaN or inf = no
    return (feature 0). Per pixel, so any band of it equals the same band of the full frame's."""
    cfg = config
    kind = cfg.depth_input
    if kind == "none":
        raise StixelError("this stixel model has no depth input (depth_input 'none')")
    d = np.asarray(depth_m)
    if d.shape != (cfg.image_height, cfg.image_width):
        raise StixelError(f"depth image is {d.shape}, the stixel model expects ({cfg.image_height}, {cfg.image_width})")
    n = cfg.image_height - top if rows is None else rows
    z = d[top : top + n].astype(np.float32, copy=False)
    ok = np.isfinite(z) & (z > 0)
    if kind == "depth":
        return np.where(ok, np.minimum(z, DEPTH_MAX_M) / DEPTH_MAX_M, 0.0).astype(np.float32)
    missing = [name for name, v in (("camera mount", mount), ("intrinsics", intrinsics)) if v is None]
    if missing:
        raise StixelError(f"depth_input 'floor_ratio' needs the frame's {' and '.join(missing)} with its depth")
    assert mount is not None and intrinsics is not None  # refused above
    intr = intrinsics
    if (intr.width, intr.height) != (cfg.image_width, cfg.image_height):
        intr = intr.scaled(cfg.image_width / intr.width, cfg.image_height / intr.height)
    zf = floor_depth(intr, mount, int(top), int(n))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = z / zf
    ok &= np.isfinite(r)
    return np.where(ok, np.clip(r, 0.0, FLOOR_RATIO_MAX) / FLOOR_RATIO_MAX, 0.0).astype(np.float32)


def halve_feature(feature: np.ndarray) -> np.ndarray:
    """A (h, W) feature in [0, 1] -> (h/2, W/2, 1) uint8 (2x2 mean, as `halve` does the RGB,
    then 255 steps of full scale): stored beside the colours as one more uint8 channel, so
    it costs a quarter of a frame's memory and reaches the network in the same units."""
    import cv2

    h, w = feature.shape
    f = np.ascontiguousarray(feature[: h - h % 2, : w - w % 2], dtype=np.float32)
    half = cv2.resize(f, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    return np.rint(np.clip(half, 0.0, 1.0) * 255.0).astype(np.uint8)[..., None]


def half_input(rgb: np.ndarray, config: StixelConfig, h_min: int | None = None, depth: np.ndarray | None = None,
               mount: CameraMount | None = None, intrinsics: Intrinsics | None = None) -> np.ndarray:
    """The network's halved band (rows, W/2, C) uint8 starting at `h_min`: `half_band` of the
    RGB, then the `depth_input` channel cut from the same rows. A depth-input model without the
    frame's depth is refused (it would be a different input, not a degraded one)."""
    cfg = config
    half = half_band(rgb, cfg, h_min)
    if cfg.depth_input == "none":
        return half
    if depth is None:
        need = "depth image (metres)" + (", camera mount and intrinsics" if cfg.depth_input == "floor_ratio" else "")
        raise StixelError(f"this stixel model has depth_input {cfg.depth_input!r}: give the frame's {need}")
    top = cfg.h_min if h_min is None else int(h_min)
    f = depth_feature(depth, cfg, mount, intrinsics, top, cfg.band_height)
    return np.concatenate([half, halve_feature(f)], axis=2)


def frame_to_stripes(rgb: np.ndarray, config: StixelConfig, h_min: int | None = None, depth: np.ndarray | None = None,
                     mount: CameraMount | None = None, intrinsics: Intrinsics | None = None) -> torch.Tensor:
    """A full RGB frame (H, W, 3) uint8 -> its stripes for the band starting at `h_min`
    (default the config's band); a depth-input model also needs the frame's depth (metres) and,
    for "floor_ratio", its mount and intrinsics (`half_input`)."""
    cfg = config
    return band_to_stripes(half_input(rgb, cfg, h_min, depth, mount, intrinsics), cfg.stripe_width // 2,
                           cfg.context_cols // 2)


@dataclass
class StixelPrediction:
    """Per stripe: row v (full resolution, NaN = free), column u, best-bin probability, bin."""

    rows: np.ndarray
    cols: np.ndarray
    confidence: np.ndarray
    bins: np.ndarray
    probs: np.ndarray = field(repr=False)

    def as_store_rows(self) -> list[int | None]:
        """Rows for Store.set_stixels (int, or None where free)."""
        return [None if not np.isfinite(r) else int(round(r)) for r in self.rows]


def decode(probs: np.ndarray, config: StixelConfig, threshold: float | None = None,
           readout: str | None = None) -> StixelPrediction:
    """Softmax outputs (S, N) of one frame -> rows where the best bin's probability exceeds the
    threshold, else free (NaN). The row is the best bin's (readout "bin") or the PL-loss's
    sub-bin row between the best bin and its more probable neighbour (readout "pl")."""
    p = np.asarray(probs, dtype=np.float64)
    thr = config.threshold if threshold is None else threshold
    how = config.readout if readout is None else readout
    if how not in READOUTS:
        raise StixelError(f"readout must be one of {', '.join(READOUTS)}, got {how!r}")
    centres = config.bin_rows()
    n = p.shape[1]
    idx = np.arange(len(p))
    k = p.argmax(axis=1)
    conf = p[idx, k]
    row = centres[k]
    if how == "pl" and n > 1:
        up = p[idx, np.maximum(k - 1, 0)]
        down = p[idx, np.minimum(k + 1, n - 1)]
        j = np.where(k == 0, 1, np.where(k == n - 1, n - 2, np.where(down >= up, k + 1, k - 1)))
        pj = p[idx, j]
        row = (conf * centres[k] + pj * centres[j]) / np.maximum(conf + pj, 1e-12)
    rows = np.where(conf > thr, row, np.nan)
    return StixelPrediction(rows, config.stripe_centres()[: len(p)], conf, k, p)


def _per_frame(value: Any, n: int, name: str) -> list[Any]:
    """One value per frame: a list/tuple of n as given, else the single value for all n."""
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise StixelError(f"{len(value)} {name} for {n} frames")
        return list(value)
    return [value] * n


def to_channels_last(model: StixelNet) -> None:
    """Convert the conv weights to channels-last once: `Module.to` walks every parameter on
    each call (0.7 ms a frame, a tenth of the forward pass)."""
    first = model.features[0]
    assert isinstance(first, nn.Conv2d)
    w = first.weight
    if not w.is_contiguous(memory_format=torch.channels_last):
        model.to(memory_format=torch.channels_last)


@torch.no_grad()
def predict_rows(
    model: StixelNet, frames: np.ndarray | list[np.ndarray], threshold: float | None = None,
    depth: np.ndarray | Sequence[np.ndarray] | None = None,
    mount: CameraMount | Sequence[CameraMount] | None = None,
    intrinsics: Intrinsics | Sequence[Intrinsics] | None = None,
) -> list[StixelPrediction]:
    """Predict every stripe of each frame; a frame's stripes are one batch (all frames' stripes
    are concatenated into one forward pass). A depth-input model (`StixelConfig.depth_input`)
    needs each frame's depth image (H, W) in metres (0 or NaN = no return; a list, one per
    frame) and, for "floor_ratio", the camera mount and intrinsics (one for all frames, or a
    list); the RGB model ignores them."""
    cfg = model.config
    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        frames = [frames]
    n = len(frames)
    depths: list[np.ndarray | None]
    mounts: list[CameraMount | None]
    intrs: list[Intrinsics | None]
    if cfg.depth_input == "none":
        depths, mounts, intrs = [None] * n, [None] * n, [None] * n
    else:
        if depth is None:
            depths = [None] * n
        elif isinstance(depth, np.ndarray) and depth.ndim == 2:
            depths = [depth]
        else:
            depths = list(depth)
        if len(depths) != n:
            raise StixelError(f"{len(depths)} depth images for {n} frames")
        mounts, intrs = _per_frame(mount, n, "mounts"), _per_frame(intrinsics, n, "intrinsics")
    # channels-last: on CPU, NCHW max-pooling of these narrow stripes is several times slower
    halves = [half_input(f, cfg, None, d, m, k) for f, d, m, k in zip(frames, depths, mounts, intrs, strict=True)]
    stripes = torch.cat([band_to_stripes(h, cfg.stripe_width // 2, cfg.context_cols // 2) for h in halves])
    stripes = stripes.contiguous(memory_format=torch.channels_last)
    band = band_tensor(np.stack(halves)) if cfg.uses_band else None
    to_channels_last(model)
    was_training = model.training
    model.eval()
    probs = torch.softmax(model(stripes, band), dim=1).float().numpy()
    model.train(was_training)
    s = cfg.n_stripes
    return [decode(probs[i * s : (i + 1) * s], cfg, threshold) for i in range(len(frames))]
