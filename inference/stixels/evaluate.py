"""Stixel evaluation as seed 002 does it: per zone (the N row positions of the detection band)
the fraction of stripes whose predicted row is within +-4 px of the label, and the mean squared
error in px^2; plus how often the model said "free" where there was an obstacle (missed) and
an obstacle where the band holds none (false alarms), which the paper's table leaves out.
"""

from __future__ import annotations

import numpy as np
import torch

from inference.stixels.data import StixelData
from inference.stixels.model import StixelConfig, StixelNet, decode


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


@torch.no_grad()
def predict_canonical(model: StixelNet, data: StixelData, batch_frames: int = 16) -> np.ndarray:
    """Predicted rows (n_images, n_stripes), NaN = free, for the default band of every image."""
    cfg = model.config
    s = cfg.n_stripes
    model.eval()
    model.to(memory_format=torch.channels_last)
    out = np.full((len(data), s), np.nan)
    for a in range(0, len(data), batch_frames):
        idx = np.arange(a, min(a + batch_frames, len(data)))
        ii = np.repeat(idx, s)
        ss = np.tile(np.arange(s), len(idx))
        x = data.batch(ii, ss, np.full(len(ii), cfg.h_min))
        probs = torch.softmax(model(x), dim=1).numpy()
        out[idx] = decode(probs, cfg).rows.reshape(len(idx), s)
    return out


def evaluate_model(model: StixelNet, data: StixelData, tol_px: float = 4.0) -> dict:
    """Seed 002's metrics on `data`'s default band, plus false alarms on stripes with no
    obstacle in the band (label free, or the obstacle's foot above the band)."""
    cfg = model.config
    pred = predict_canonical(model, data)
    m = evaluate_rows(pred, data.labels, cfg, tol_px)
    with np.errstate(invalid="ignore"):
        empty = ~np.isfinite(data.labels) | (data.labels < cfg.h_min)
    m["false_alarm"] = float(np.isfinite(pred[empty]).mean()) if empty.any() else None
    m["n_empty"] = int(empty.sum())
    return m
