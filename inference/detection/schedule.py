"""The training settings and the learning-rate schedule of phased detector fine-tuning.

``TrainConfig`` holds every setting of a run (saved in each checkpoint, so a resumed run keeps
them); ``lr_factor`` is the multiplier of the base learning rate at a point of a phase (linear
warm-up times a cosine or step decay); ``phase_shares`` splits a time budget between the
phases; ``epoch_order`` is one rank's sample order for an epoch. Pure functions of the
settings and a seed, so ``train.py`` and its tests can reason about a schedule without a model.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from inference.detection.checkpoint import plain
from inference.detection.errors import DetectorError

PHASE_SHARE = {1: 0.7, 2: 0.1, 3: 0.2}  # default budget split of the context phases


@dataclass
class TrainConfig:
    """Training settings; saved in every checkpoint. Epoch counts are per phase and only
    apply without a time budget."""

    phases: tuple[int, ...] = (1,)
    epochs: int = 12
    lr: float = 0.02
    momentum: float = 0.9
    weight_decay: float = 1e-4
    batch_size: int = 4
    schedule: str = "cosine"  # or "step" (lr_steps / gamma)
    warmup_iters: int | None = None  # None: warmup_frac of each phase
    warmup_frac: float = 0.1
    warmup_factor: float = 0.001
    final_lr_factor: float = 0.02
    lr_steps: tuple[int, ...] = (8, 11)  # "step": epochs (within a phase) where lr *= gamma
    gamma: float = 0.1
    grad_clip: float | None = 10.0
    max_iters_per_epoch: int | None = None
    time_budget_s: float | None = None  # training time of the whole run (validation excluded)
    phase_budget: tuple[float, ...] | None = None  # shares of the budget per phase
    val_points: int = 6  # validations per (budget) phase, evenly spaced, the last at its end
    val_score_thresh: float = 0.5
    eval_every: int = 1  # without a budget: validate every N epochs
    seed: int = 0
    log_every: int = 10
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("lr", "momentum", "weight_decay", "warmup_factor", "final_lr_factor",
                     "gamma", "warmup_frac"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise DetectorError(f"training setting {name} must be a finite number >= 0,"
                                    f" got {value!r}")
        if not self.lr > 0:
            raise DetectorError(f"training setting lr must be > 0, got {self.lr!r}")
        if self.time_budget_s is not None and not (math.isfinite(self.time_budget_s)
                                                   and self.time_budget_s > 0):
            raise DetectorError(f"time budget must be a positive number of seconds, got"
                                f" {self.time_budget_s!r}")
        if self.schedule not in ("cosine", "step"):
            raise DetectorError(f"unknown lr schedule {self.schedule!r}; choose cosine or step")
        if self.batch_size < 1 or self.epochs < 1:
            raise DetectorError("batch_size and epochs must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        return plain(asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        for key in ("phases", "lr_steps", "phase_budget"):
            if known.get(key) is not None:
                known[key] = tuple(known[key])
        return cls(**known)


def lr_factor(cfg: TrainConfig, progress: float, step: int, epoch: int) -> float:
    """Multiplier of the base lr at ``progress`` (0..1) of a phase, its ``step``-th step."""
    if cfg.warmup_iters is not None:
        alpha = min(step / max(cfg.warmup_iters, 1), 1.0)
    else:
        alpha = min(progress / cfg.warmup_frac, 1.0) if cfg.warmup_frac > 0 else 1.0
    warm = cfg.warmup_factor * (1 - alpha) + alpha
    if cfg.schedule == "step":
        if cfg.time_budget_s is not None:  # the steps as fractions of the phase
            return warm * cfg.gamma ** sum(progress >= s / cfg.epochs for s in cfg.lr_steps)
        return warm * cfg.gamma ** sum(epoch >= s for s in cfg.lr_steps)
    p = min(max(progress, 0.0), 1.0)
    return warm * (cfg.final_lr_factor + (1 - cfg.final_lr_factor) * 0.5 * (1 + math.cos(math.pi * p)))


def phase_shares(cfg: TrainConfig) -> list[float]:
    """Each phase's share of the time budget (``phase_budget`` or PHASE_SHARE), summing to 1."""
    shares = list(cfg.phase_budget or [])[: len(cfg.phases)]
    if len(shares) < len(cfg.phases):
        shares = [PHASE_SHARE[p] for p in cfg.phases]
    total = sum(shares)
    if not total > 0 or any(s < 0 for s in shares):
        raise DetectorError(f"phase budget shares must be >= 0 with a positive sum, got {shares}")
    return [s / total for s in shares]


def epoch_order(n: int, seed: int, rank: int, world: int, batch: int) -> list[int]:
    """This rank's sample order for one epoch (drop-last under DDP, so ranks stay in step)."""
    g = torch.Generator().manual_seed(seed)
    order: list[int] = torch.randperm(n, generator=g).tolist()
    if world > 1:
        usable = (n // (world * batch)) * world * batch
        order = order[:usable][rank::world]
    return order
