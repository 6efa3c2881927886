"""PL-loss against a direct evaluation of its formula, and its gradient's direction."""

from __future__ import annotations

import numpy as np
import torch

from inference.stixels.loss import pl_loss
from inference.stixels.model import StixelConfig


def _direct(probs: np.ndarray, y: float, c: np.ndarray) -> float:
    """P(y) exactly as written in the issue, one stripe, plain Python."""
    n = len(c)
    if y >= c[-1]:
        return probs[n - 1]
    if y <= c[0]:
        return probs[0]
    for i in range(n - 1):
        if c[i] <= y < c[i + 1]:
            d = c[i + 1] - c[i]
            return probs[i] * (c[i + 1] - y) / d + probs[i + 1] * (y - c[i]) / d
    raise AssertionError


def test_loss_equals_direct_formula() -> None:
    cfg = StixelConfig()
    c = cfg.bin_rows()
    rng = np.random.default_rng(0)
    logits = torch.tensor(rng.normal(size=(40, 50)) * 2, dtype=torch.float64)
    y = rng.uniform(280, 480, 40)
    y[:4] = [280.0, 284.0, c[-1], 479.5]  # first centre, a centre, last centre, clamped
    y[4] = np.nan  # a free stripe: not counted
    probs = torch.softmax(logits, 1).numpy()
    direct = [-np.log(_direct(probs[k], y[k], c)) for k in range(40) if np.isfinite(y[k])]
    ours = pl_loss(logits, torch.tensor(y), torch.tensor(c, dtype=torch.float64))
    assert abs(float(ours) - np.mean(direct)) < 1e-10


def test_all_free_batch_is_zero_and_differentiable() -> None:
    logits = torch.randn(3, 50, requires_grad=True)
    loss = pl_loss(logits, torch.full((3,), float("nan")), torch.arange(50.0))
    loss.backward()
    assert loss.item() == 0.0 and torch.all(logits.grad == 0)


def test_gradient_moves_mass_to_the_bracketing_bins() -> None:
    cfg = StixelConfig()
    c = torch.tensor(cfg.bin_rows())
    y = torch.tensor([301.0, 441.0])  # between bins 5 (300) and 6 (304); 40 (440) and 41
    logits = torch.zeros(2, 50, dtype=torch.float64, requires_grad=True)
    before = torch.softmax(logits, 1).detach()
    loss = pl_loss(logits, y, c)
    loss.backward()
    g = logits.grad
    # descent direction raises bins 5 and 40 (the heavier neighbour) and lowers far bins
    assert g[0, 5] < 0 and g[1, 40] < 0
    far = [k for k in range(50) if k not in (5, 6)]
    assert torch.all(g[0, far] > 0)
    opt = torch.optim.SGD([logits], lr=5.0)
    for _ in range(100):
        opt.zero_grad()
        pl_loss(logits, y, c).backward()
        opt.step()
    after = torch.softmax(logits, 1).detach()
    assert after[0, 5] + after[0, 6] > 0.9 > before[0, 5] + before[0, 6]
    assert after[0].argmax() == 5 and after[1].argmax() == 40  # nearer centre wins
