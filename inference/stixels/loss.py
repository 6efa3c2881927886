"""PL-loss (piecewise-linear probability loss, StixelNet, BMVC 2015).

With bin centres c_i and softmax outputs a_i, a target row y with c_i <= y < c_{i+1} has
    P(y) = a_i (c_{i+1} - y) / (c_{i+1} - c_i) + a_{i+1} (y - c_i) / (c_{i+1} - c_i),
and the loss is -log P(y), averaged over the stripes that have an obstacle. A target at or
beyond the last centre is clamped to it (P = a_{N-1}), one before the first to the first
(P = a_0). Unlike cross-entropy on the nearest bin, the two neighbouring bins share the target
in proportion to its position between them, so the network can express sub-bin rows.
"""

from __future__ import annotations

import torch


def pl_loss(logits: torch.Tensor, target_rows: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Mean -log P(y) over stripes whose target row is finite (NaN = free, not counted).

    logits (B, N), target_rows (B,) in the same units as centres (N,), increasing and evenly
    or unevenly spaced. Computed in log space (logsumexp) for stability. With no obstacle
    stripe in the batch the loss is 0 (still connected to the graph).
    """
    if logits.ndim != 2 or logits.shape[1] != centres.numel():
        raise ValueError(f"logits {tuple(logits.shape)} do not match {centres.numel()} bin centres")
    keep = torch.isfinite(target_rows)
    if not bool(keep.any()):
        return logits.sum() * 0.0
    logp = torch.log_softmax(logits[keep], dim=1)
    y = target_rows[keep].to(logp.dtype)
    c = centres.to(logp.dtype)
    n = c.numel()
    y = y.clamp(min=float(c[0]), max=float(c[-1]))
    i = (torch.searchsorted(c, y, right=True) - 1).clamp(0, n - 2)
    c0, c1 = c[i], c[i + 1]
    w1 = (y - c0) / (c1 - c0)  # weight of bin i+1; at the last centre w1 = 1 -> P = a_{N-1}
    w0 = 1.0 - w1
    rows = torch.arange(len(y))
    lp0 = logp[rows, i] + torch.log(w0)
    lp1 = logp[rows, i + 1] + torch.log(w1)
    log_p = torch.logsumexp(torch.stack([lp0, lp1], dim=1), dim=1)
    return -log_p.mean()


