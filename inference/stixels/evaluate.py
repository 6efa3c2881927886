"""Stixel evaluation as Macias-Garcia et al. do it: per zone (the N row positions of the detection band)
the fraction of stripes whose predicted row is within +-4 px of the label, and the mean squared
error in px^2; plus how often the model said "free" where there was an obstacle (missed) and
an obstacle where the band holds none (false alarms), which the paper's table leaves out.

Definitions (Macias-Garcia et al., section VI.A): a stripe counts when its label lies in the band
[h_min, h_max). "within" is over all those stripes; a "free" answer on one of them is a miss
and fails within. The MSE is "between real and detected positions": over the stripes the
model did not call free, gross errors included. (It cannot be over the within-tolerance
stripes only: those have MSE <= 16 px^2, and the paper reports 41.51.) Because a high
threshold could buy a low MSE by calling hard stripes free, "missed" is always reported beside
it, and the threshold is chosen on the validation split by `correct` (every stripe, obstacle or
empty, answered right), never by MSE or on test.
"""

from __future__ import annotations

import numpy as np
import torch

from inference.stixels.data import StixelData
from inference.stixels.model import StixelConfig, StixelError, StixelNet, decode, to_channels_last


def evaluate_rows(pred: np.ndarray, label: np.ndarray, config: StixelConfig, tol_px: float = 4.0) -> dict:
    """Metrics for predicted rows vs label rows (both full-resolution px; pred NaN = free).

    Only stripes whose label lies in the band [h_min, h_max) count. MSE is over the stripes
    the model did not call free (as the paper's "between real and detected positions").
    """
    p = np.asarray(pred, float).ravel()
    y = np.asarray(label, float).ravel()
    with np.errstate(invalid="ignore"):
        inb = np.isfinite(y) & (y >= config.h_min) & (y < config.h_max)
    p, y = p[inb], y[inb]
    det = np.isfinite(p)
    err = np.where(det, p - y, np.nan)
    within = det & (np.abs(np.nan_to_num(err, nan=np.inf)) <= tol_px)
    zone = np.clip(((y - config.h_min) / config.bin_step).astype(int), 0, config.n_bins - 1)
    zones = []
    for z in range(config.n_bins):
        m = zone == z
        n = int(m.sum())
        dm = m & det
        zones.append({
            "zone": z,
            "row_from": float(config.h_min + z * config.bin_step),
            "n": n,
            "within": float(within[m].mean()) if n else None,
            "mse_px2": float(np.mean(err[dm] ** 2)) if dm.any() else None,
        })
    n = len(y)
    return {
        "n": n,
        "tol_px": tol_px,
        "within": float(within.mean()) if n else None,
        "mse_px2": float(np.mean(err[det] ** 2)) if det.any() else None,
        "missed": float((~det).mean()) if n else None,
        "zones": zones,
    }


def data_for(model: StixelNet, data: StixelData) -> StixelData:
    """`data` cut for `model`'s input: the stored halved frames and per-stripe labels do not
    depend on the model, but the windows `StixelData.batch` cuts do (the context columns
    each side). Comparing two models on one loaded split (the job's promotion check scores
    the active model on the new model's val data) must give each its own windows. Frames
    of another size or labels of another stripe width cannot be re-cut and are refused. An RGB
    model scored on data loaded with a depth channel sees the RGB channels alone; a depth-input
    model needs data loaded with its own depth channel (`load_stixel_data` with its config)."""
    cfg, have = model.config, data.config
    if cfg == have:
        return data
    if (cfg.image_width, cfg.image_height, cfg.stripe_width) != (have.image_width, have.image_height, have.stripe_width):
        raise StixelError(f"data are {have.image_width}x{have.image_height} frames with {have.stripe_width}-px stripes, "
                          f"the model expects {cfg.image_width}x{cfg.image_height} with {cfg.stripe_width}-px stripes")
    images = data.images
    if cfg.depth_input != have.depth_input:
        if cfg.depth_input != "none":
            raise StixelError(f"the model has depth_input {cfg.depth_input!r}, the data were loaded with "
                              f"{have.depth_input!r}: load them with the model's config")
        images = images[..., :3]  # a view: the RGB channels, not a copy of the frames
    return StixelData(images, data.labels, data.image_ids, cfg)


@torch.no_grad()
def canonical_probs(model: StixelNet, data: StixelData, batch_frames: int = 16) -> np.ndarray:
    """Softmax outputs (n_images, n_stripes, n_bins) for the default band of every image."""
    cfg = model.config
    data = data_for(model, data)
    s = cfg.n_stripes
    model.eval()
    to_channels_last(model)
    out = np.zeros((len(data), s, cfg.n_bins), np.float32)
    for a in range(0, len(data), batch_frames):
        idx = np.arange(a, min(a + batch_frames, len(data)))
        ii = np.repeat(idx, s)
        ss = np.tile(np.arange(s), len(idx))
        x = data.batch(ii, ss, np.full(len(ii), cfg.h_min))
        band = data.bands(idx, np.full(len(idx), cfg.h_min)) if cfg.uses_band else None
        out[idx] = torch.softmax(model(x, band), dim=1).numpy().reshape(len(idx), s, -1)
    return out


def rows_from_probs(probs: np.ndarray, config: StixelConfig, threshold: float | None = None,
                    readout: str | None = None) -> np.ndarray:
    """Decoded rows (n_images, n_stripes), NaN = free, from `canonical_probs` output."""
    n, s, k = probs.shape
    return decode(probs.reshape(n * s, k), config, threshold, readout).rows.reshape(n, s)


def predict_canonical(model: StixelNet, data: StixelData, batch_frames: int = 16) -> np.ndarray:
    """Predicted rows (n_images, n_stripes), NaN = free, for the default band of every image."""
    return rows_from_probs(canonical_probs(model, data, batch_frames), model.config)


def empty_mask(labels: np.ndarray, config: StixelConfig) -> np.ndarray:
    """Stripes with no obstacle foot in the default band (label free, or the foot above it)."""
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(labels) | (labels < config.h_min)


def metrics_from_rows(pred: np.ndarray, labels: np.ndarray, config: StixelConfig, tol_px: float = 4.0) -> dict:
    """`evaluate_rows` plus false alarms on empty stripes and `correct`: the fraction of all
    stripes answered right (obstacle in band: row within tol; no obstacle in band: free)."""
    m = evaluate_rows(pred, labels, config, tol_px)
    empty = empty_mask(labels, config)
    m["false_alarm"] = float(np.isfinite(pred[empty]).mean()) if empty.any() else None
    m["n_empty"] = int(empty.sum())
    total = m["n"] + m["n_empty"]
    if total:
        m["correct"] = ((m["within"] or 0.0) * m["n"] + (1.0 - (m["false_alarm"] or 0.0)) * m["n_empty"]) / total
    else:
        m["correct"] = None
    return m


def evaluate_model(model: StixelNet, data: StixelData, tol_px: float = 4.0) -> dict:
    """Macias-Garcia et al.'s metrics on `data`'s default band, plus false alarms on stripes with no
    obstacle in the band (label free, or the obstacle's foot above the band)."""
    return metrics_from_rows(predict_canonical(model, data), data.labels, model.config, tol_px)


def sweep_thresholds(probs: np.ndarray, labels: np.ndarray, config: StixelConfig,
                     candidates: np.ndarray | None = None, tol_px: float = 4.0) -> tuple[float, list[dict]]:
    """The free/obstacle threshold that maximises `correct` for softmax outputs `probs`
    (n_images, n_stripes, n_bins) of a validation split (never the test split): the
    within-4-px fraction alone rewards never saying "free", false alarms alone reward always
    saying it, so the choice weighs every stripe once. Ties go to the higher threshold (fewer
    false alarms). Returns it and the sweep."""
    cand = np.round(np.arange(0.05, 0.96, 0.05), 2) if candidates is None else np.asarray(candidates, float)
    sweep = []
    for t in cand:
        m = metrics_from_rows(rows_from_probs(probs, config, float(t)), labels, config, tol_px)
        sweep.append({"threshold": float(t), **{k: m[k] for k in ("correct", "within", "mse_px2", "missed", "false_alarm")}})
    best = max(sweep, key=lambda r: (-1.0 if r["correct"] is None else r["correct"], r["threshold"]))
    return best["threshold"], sweep


def choose_threshold(model: StixelNet, data: StixelData, candidates: np.ndarray | None = None,
                     tol_px: float = 4.0) -> tuple[float, list[dict]]:
    """`sweep_thresholds` on the model's outputs for `data` (the val split)."""
    return sweep_thresholds(canonical_probs(model, data), data.labels, model.config, candidates, tol_px)
