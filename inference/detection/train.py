"""Phased fine-tuning (seed 000), resumable at any step, one process or under torchrun.

Phases (each selectable):
  1. backbone + RPN + (context-aware) box head, the whole detector;
  2. the context encoder on its own copy of the backbone, trained on the image-level task the
     paper gives it ("capture object classes appearing in the entire image": multi-label
     presence, BCE), then copied back into the detector;
  3. context encoder + its FC layers (box head, predictor), backbone and RPN frozen.
The baseline arch has only phase 1. SGD with momentum; each phase's learning rate is a linear
warm-up times a cosine decay (or step decay) over the phase's progress.

A budget is a schedule: with ``time_budget_s`` each phase owns a share of the training time
(``phase_budget``; context default 70/10/20 %) and its progress is the share of that time it
has used, so warm-up, decay and every phase always fit the budget on whatever machine runs
it; a slower machine just takes fewer steps (reported). Validation runs at ``val_points``
regular points of each phase (and at its end) and is not charged to the budget; ``best.pt``
keeps the best val mAP@0.5, ``last.pt`` (with optimizer state) is written at every
validation point and epoch end. Every step's random draws are seeded by its index, so a
re-run with the same work dir resumes exactly where ``last.pt`` stopped. A non-finite loss
stops training with a DetectorError naming the step.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, Dataset

from inference.detection.checkpoint import plain, read_checkpoint, save_checkpoint
from inference.detection.context import context_parameters
from inference.detection.data import collate
from inference.detection.errors import DetectorError
from inference.detection.evaluate import compute_metrics, predict

ProgressFn = Callable[[float, str], None]
LogFn = Callable[[str], None]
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
    extra: dict = field(default_factory=dict)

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

    def to_dict(self) -> dict:
        return plain(asdict(self))

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        for key in ("phases", "lr_steps", "phase_budget"):
            if known.get(key) is not None:
                known[key] = tuple(known[key])
        return cls(**known)


def _rank() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _device() -> torch.device:
    """cuda:<local rank> when a GPU is there (nccl under torchrun), else the CPU (gloo)."""
    if torch.cuda.is_available():
        import os

        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def _check_phases(phases: Sequence[int], arch: str) -> None:
    for p in phases:
        if p not in (1, 2, 3):
            raise DetectorError(f"unknown phase {p}; phases are 1, 2, 3")
        if p in (2, 3) and arch != "context":
            raise DetectorError(f"phase {p} trains the context encoder: it needs arch 'context'")


class _ContextClassifier(nn.Module):
    """Phase 2: backbone copy -> context encoder -> class-presence logits."""

    def __init__(self, model: nn.Module, num_classes: int) -> None:
        super().__init__()
        heads = model.roi_heads
        self.backbone = copy.deepcopy(model.backbone)
        self.encoder = copy.deepcopy(heads.context_encoder)
        self.level = heads.context_level
        self.transform = model.transform
        self.classify = nn.Linear(self.encoder.out_channels, num_classes)

    def forward(self, images: list[torch.Tensor], targets: list[dict]) -> dict[str, torch.Tensor]:
        batch, _ = self.transform(images, None)
        feats = self.backbone(batch.tensors)
        logits = self.classify(self.encoder(feats[self.level]))
        present = torch.zeros_like(logits)
        for i, t in enumerate(targets):
            present[i, t["labels"]] = 1.0
        return {"loss_presence": F.binary_cross_entropy_with_logits(logits, present)}


def _phase_module(model: nn.Module, phase: int, num_classes: int) -> nn.Module:
    """What the phase's optimiser updates, with everything else frozen."""
    for p in model.parameters():
        p.requires_grad_(True)
    if phase == 1:
        _respect_frozen_backbone(model)
        return model
    if phase == 2:
        module = _ContextClassifier(model, num_classes)
        frozen = getattr(model, "_hazardnav_frozen", set())
        for n, p in module.backbone.named_parameters():
            p.requires_grad_(f"backbone.{n}" not in frozen)
        return module
    for p in model.parameters():
        p.requires_grad_(False)
    for p in context_parameters(model):
        p.requires_grad_(True)
    return model


def _respect_frozen_backbone(model: nn.Module) -> None:
    """Keep the layers the builder froze (trainable_backbone_layers) frozen in phase 1."""
    frozen = getattr(model, "_hazardnav_frozen", set())
    for n, p in model.named_parameters():
        if n in frozen:
            p.requires_grad_(False)


def _set_train_mode(module: nn.Module, model: nn.Module, phase: int) -> None:
    module.train()
    if phase == 3:
        model.backbone.eval()  # frozen: keep BN statistics too
        model.rpn.eval()
        model.roi_heads.train()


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


def _sync_buffers(module: nn.Module) -> None:
    """BN running stats differ per rank after the last forward; rank 0's are the model's."""
    if _rank()[1] > 1:
        for b in module.buffers():
            dist.broadcast(b.data, src=0)


def _shared(value: float, device: torch.device) -> float:
    """Every rank takes rank 0's value (its clock decides the schedule)."""
    if _rank()[1] == 1:
        return value
    t = torch.tensor([float(value)], device=device, dtype=torch.float64)
    dist.broadcast(t, src=0)
    return float(t.item())


def phase_shares(cfg: TrainConfig) -> list[float]:
    shares = list(cfg.phase_budget or [])[: len(cfg.phases)]
    if len(shares) < len(cfg.phases):
        shares = [PHASE_SHARE[p] for p in cfg.phases]
    total = sum(shares)
    if not total > 0 or any(s < 0 for s in shares):
        raise DetectorError(f"phase budget shares must be >= 0 with a positive sum, got {shares}")
    return [s / total for s in shares]


def _epoch_order(n: int, seed: int, rank: int, world: int, batch: int) -> list[int]:
    """This rank's sample order for one epoch (drop-last under DDP, so ranks stay in step)."""
    g = torch.Generator().manual_seed(seed)
    order = torch.randperm(n, generator=g).tolist()
    if world > 1:
        usable = (n // (world * batch)) * world * batch
        order = order[:usable][rank::world]
    return order


class _Run:
    """One training run's mutable state and the steps that change it."""

    def __init__(self, model: nn.Module, train_set: Dataset, val_set: Dataset | None,
                 classes: Sequence[str], build_config: dict, cfg: TrainConfig, work_dir: Path,
                 progress: ProgressFn | None, log: LogFn | None) -> None:
        self.rank, self.world = _rank()
        self.main = self.rank == 0
        self.model, self.train_set, self.val_set = model, train_set, val_set
        self.classes, self.build, self.cfg = list(classes), build_config, cfg
        self.last_path, self.best_path = work_dir / "last.pt", work_dir / "best.pt"
        self.say = log if (log is not None and self.main) else (lambda _line: None)
        self.report = progress if progress is not None else (lambda _f, _m: None)
        self.device = _device()
        self.shares = phase_shares(cfg) if cfg.time_budget_s is not None else None
        self.state: dict[str, Any] = {
            "phase_index": 0, "epoch": 0, "batch": 0, "step": 0, "iteration": 0,
            "best_map50": -1.0, "history": [], "elapsed_s": 0.0, "eval_s": 0.0,
            "trained_s": 0.0, "phase_start_s": 0.0, "val_done": 0, "images": 0}
        self.resume: dict | None = None
        self.window = {"loss": 0.0, "n": 0}
        self.clock = (time.monotonic(), 0.0)  # (started, elapsed before this process)

    def elapsed(self) -> float:
        return self.clock[1] + time.monotonic() - self.clock[0]

    # -- schedule -----------------------------------------------------------------------
    def iters_per_epoch(self) -> int:
        per_rank = len(_epoch_order(len(self.train_set), 0, self.rank, self.world,
                                    self.cfg.batch_size))
        iters = math.ceil(per_rank / self.cfg.batch_size) if self.world == 1 else \
            per_rank // self.cfg.batch_size
        if self.cfg.max_iters_per_epoch is not None:
            iters = min(iters, self.cfg.max_iters_per_epoch)
        if iters == 0:
            raise DetectorError("the training set is empty (or smaller than one batch per rank)")
        return iters

    def phase_length_s(self) -> float:
        assert self.shares is not None and self.cfg.time_budget_s is not None
        return self.cfg.time_budget_s * self.shares[self.state["phase_index"]]

    def progress(self, iters: int) -> float:
        """Share of the current phase done (time in budget mode, steps otherwise)."""
        s = self.state
        if self.shares is not None:
            used = s["trained_s"] - s["phase_start_s"]
            return _shared(used / max(self.phase_length_s(), 1e-9), self.device)
        return s["step"] / (self.cfg.epochs * iters)

    def overall(self, iters: int) -> float:
        s = self.state
        if self.shares is not None:
            return s["trained_s"] / self.cfg.time_budget_s
        return (s["phase_index"] + self.progress(iters)) / len(self.cfg.phases)

    # -- one phase -----------------------------------------------------------------------
    def run_phase(self) -> None:
        s, cfg = self.state, self.cfg
        phase = cfg.phases[s["phase_index"]]
        module = _phase_module(self.model, phase, len(self.classes) + 1).to(self.device)
        resume, self.resume = self.resume, None
        if phase == 2 and resume is not None and "phase2_module" in resume:
            module.load_state_dict(resume["phase2_module"])
        params = [p for p in module.parameters() if p.requires_grad]
        optimizer = torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum,
                                    weight_decay=cfg.weight_decay)
        if resume is not None and "optimizer" in resume:
            optimizer.load_state_dict(resume["optimizer"])
        wrapped = module
        if self.world > 1:
            wrapped = nn.parallel.DistributedDataParallel(
                module, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True)
        iters = self.iters_per_epoch()
        ctx = {"phase": phase, "module": module, "wrapped": wrapped, "optimizer": optimizer,
               "params": params, "iters": iters}
        while not self.phase_done(iters):
            self.run_epoch(ctx)
        if phase == 2:
            self.model.roi_heads.context_encoder.load_state_dict(module.encoder.state_dict())
        self.state.update(self.advanced())

    def phase_done(self, iters: int) -> bool:
        if self.shares is not None:
            return self.progress(iters) >= 1.0
        return self.state["epoch"] >= self.cfg.epochs

    def run_epoch(self, ctx: dict) -> None:
        s, cfg = self.state, self.cfg
        iters, phase = ctx["iters"], ctx["phase"]
        epoch_seed = cfg.seed * 100003 + s["phase_index"] * 1009 + s["epoch"]
        if hasattr(self.train_set, "set_epoch"):
            self.train_set.set_epoch(s["phase_index"] * 1000 + s["epoch"])
        order = _epoch_order(len(self.train_set), epoch_seed, self.rank, self.world,
                             cfg.batch_size)[s["batch"] * cfg.batch_size:]
        loader = DataLoader(self.train_set, batch_size=cfg.batch_size, sampler=order,
                            collate_fn=collate, drop_last=self.world > 1)
        _set_train_mode(ctx["module"], self.model, phase)
        for images, targets in loader:
            if s["batch"] >= iters:
                break
            self.step(ctx, images, targets)
            if self.phase_done(iters):
                break
            if self.shares is not None and self.val_due(iters):
                self.checkpoint(ctx, validate=True)
                _set_train_mode(ctx["module"], self.model, phase)
        if s["batch"] >= iters:
            s["epoch"] += 1
            s["batch"] = 0
        finished = self.phase_done(iters)
        if self.shares is None or finished or s["batch"] == 0:
            every = (s["epoch"] % cfg.eval_every == 0) if self.shares is None else False
            self.checkpoint(ctx, validate=finished or every)

    def val_due(self, iters: int) -> bool:
        point = (self.state["val_done"] + 1) / max(self.cfg.val_points, 1)
        return self.state["val_done"] + 1 < self.cfg.val_points and self.progress(iters) >= point

    def step(self, ctx: dict, images: list, targets: list) -> None:
        s, cfg = self.state, self.cfg
        started = time.monotonic()
        # Every random draw of a step (RPN/RoI sampling) is seeded by its index, so a resumed
        # run continues exactly as an uninterrupted one would.
        torch.manual_seed(cfg.seed * 7919 + s["iteration"] * 31 + self.rank)
        factor = lr_factor(cfg, self.progress(ctx["iters"]), s["step"], s["epoch"])
        for group in ctx["optimizer"].param_groups:
            group["lr"] = cfg.lr * factor
        images = [im.to(self.device, non_blocking=True) for im in images]
        targets = [{k: v.to(self.device) for k, v in t.items() if k in ("boxes", "labels")}
                   for t in targets]
        loss_dict = ctx["wrapped"](images, targets)
        loss = sum(loss_dict.values())
        value = float(loss.item())
        if not math.isfinite(value):
            raise DetectorError(
                f"training stopped at step {s['iteration'] + 1} (phase {ctx['phase']}, epoch"
                f" {s['epoch'] + 1}): the loss is {value}; lower the learning rate"
                f" (lr {cfg.lr:g})")
        ctx["optimizer"].zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip:
            torch.nn.utils.clip_grad_norm_(ctx["params"], cfg.grad_clip)
        ctx["optimizer"].step()
        s["iteration"] += 1
        s["step"] += 1
        s["batch"] += 1
        s["images"] += len(images) * self.world
        s["trained_s"] += time.monotonic() - started
        self.window["loss"] += value
        self.window["n"] += 1
        if s["step"] % cfg.log_every == 0 or s["step"] == 1:
            parts = " ".join(f"{k} {v.item():.4f}" for k, v in loss_dict.items())
            self.say(f"phase {ctx['phase']} epoch {s['epoch'] + 1} step {s['step']}"
                     f" loss {value:.4f} ({parts}) lr {cfg.lr * factor:.5f}")
        self.report(min(self.overall(ctx["iters"]), 0.999),
                    f"phase {ctx['phase']} epoch {s['epoch'] + 1} step {s['step']}"
                    f" loss {value:.3f}")

    # -- validation and checkpoints ---------------------------------------------------------
    def checkpoint(self, ctx: dict, *, validate: bool) -> None:
        s, cfg, phase = self.state, self.cfg, ctx["phase"]
        if phase == 2:
            self.model.roi_heads.context_encoder.load_state_dict(ctx["module"].encoder.state_dict())
        _sync_buffers(ctx["module"])
        n = self.window["n"]
        record: dict[str, Any] = {
            "phase": phase, "epoch": s["epoch"] if s["batch"] == 0 else s["epoch"] + 1,
            "step": s["step"], "iterations": n, "loss": self.window["loss"] / max(n, 1),
            "lr": ctx["optimizer"].param_groups[0]["lr"], "trained_s": s["trained_s"]}
        self.window = {"loss": 0.0, "n": 0}
        if validate:
            s["val_done"] += 1
        if validate and self.val_set is not None and self.main:
            eval_start = time.monotonic()
            gts, preds, ips = predict(self.model, self.val_set, batch_size=cfg.batch_size)
            val = compute_metrics(gts, preds, self.classes, score_thresh=cfg.val_score_thresh,
                                  by_occlusion=False)
            record.update(val_map50=val["map50"], val_map=val["map"], val_recall=val["recall"],
                          val_precision=val["precision"], val_images_per_s=ips)
            s["eval_s"] += time.monotonic() - eval_start
        s["history"].append(plain(record))
        s["elapsed_s"] = self.elapsed()
        finished = self.phase_done(ctx["iters"])
        # A finished phase's checkpoint resumes at the next phase.
        next_state = self.advanced() if finished else dict(s)
        if self.main:
            self._write(ctx, record, next_state, finished)
        s["best_map50"] = next_state["best_map50"]
        if self.world > 1:
            dist.barrier()

    def advanced(self) -> dict[str, Any]:
        """The state at the start of the next phase."""
        s = dict(self.state)
        s.update(phase_index=s["phase_index"] + 1, epoch=0, batch=0, step=0, val_done=0,
                 phase_start_s=s["trained_s"])
        return s

    def _write(self, ctx: dict, record: dict, next_state: dict, finished: bool) -> None:
        s = self.state
        vm = record.get("val_map50")
        improved = vm is not None and math.isfinite(vm) and vm > s["best_map50"]
        if improved:
            s["best_map50"] = next_state["best_map50"] = vm
        metrics = plain({k: v for k, v in record.items() if k.startswith("val_")})
        extra: dict[str, Any] = {"train_state": plain(next_state), "training": self.cfg.to_dict()}
        if not finished:
            extra["optimizer"] = ctx["optimizer"].state_dict()
            if ctx["phase"] == 2:
                extra["phase2_module"] = ctx["module"].state_dict()
        if improved:
            save_checkpoint(self.best_path, self.model, classes=self.classes, config=self.build,
                            metrics=metrics, training=self.cfg.to_dict(),
                            train_state=plain(next_state))
        save_checkpoint(self.last_path, self.model, classes=self.classes, config=self.build,
                        metrics=metrics, **extra)
        val_txt = f" val mAP@0.5 {vm:.4f}" if vm is not None else ""
        where = (f"epoch {record['epoch']} done" if s["batch"] == 0 or finished else
                 f"step {record['step']} (epoch {record['epoch']})")
        self.say(f"phase {record['phase']} {where}: mean loss {record['loss']:.4f}"
                 f"{val_txt}{' (best)' if improved else ''}")

    # -- the whole run -------------------------------------------------------------------
    def load_resume(self) -> None:
        if not self.last_path.is_file():
            return
        ckpt = read_checkpoint(self.last_path)
        if "train_state" not in ckpt or "step" not in ckpt["train_state"]:
            self.say(f"{self.last_path}: not a resumable checkpoint of this version; starting"
                     " afresh")
            return
        self.model.load_state_dict(ckpt["state_dict"])
        self.state.update(ckpt["train_state"])
        if self.state["phase_index"] >= len(self.cfg.phases):
            self.say(f"{self.last_path}: training already finished; nothing to resume")
            return
        self.resume = ckpt
        self.clock = (time.monotonic(), float(self.state["elapsed_s"]))
        self.say(f"resuming from {self.last_path}: phase"
                 f" {self.cfg.phases[self.state['phase_index']]}, step {self.state['step']}")

    def run(self) -> dict[str, Any]:
        while self.state["phase_index"] < len(self.cfg.phases):
            self.run_phase()
        for p in self.model.parameters():
            p.requires_grad_(True)
        _respect_frozen_backbone(self.model)
        s = self.state
        s["elapsed_s"] = self.elapsed()
        self.report(1.0, "training finished")
        per_image = s["trained_s"] / s["images"] if s["images"] else None
        return plain({
            "best_map50": s["best_map50"] if s["best_map50"] >= 0 else None,
            "best_checkpoint": str(self.best_path) if self.best_path.is_file() else None,
            "last_checkpoint": str(self.last_path),
            "history": s["history"],
            "iterations": s["iteration"],
            "images_seen": s["images"],
            "train_s": s["trained_s"],
            "step_s_per_image": per_image,
            "stopped_by_budget": self.shares is not None,
            "elapsed_s": s["elapsed_s"],
        })


def train(
    model: nn.Module,
    train_set: Dataset,
    val_set: Dataset | None,
    *,
    classes: Sequence[str],
    build_config: dict,
    config: TrainConfig,
    work_dir: Path,
    progress: ProgressFn | None = None,
    log: LogFn | None = None,
) -> dict[str, Any]:
    """Train in place (model ends with the last weights); returns metrics and checkpoint paths."""
    _check_phases(config.phases, build_config["arch"])
    work_dir = Path(work_dir)
    run = _Run(model, train_set, val_set, classes, build_config, config, work_dir, progress, log)
    model.to(run.device)
    if not hasattr(model, "_hazardnav_frozen"):
        model._hazardnav_frozen = {n for n, p in model.named_parameters() if not p.requires_grad}
    run.load_resume()
    return run.run()
