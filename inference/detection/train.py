"""Phased fine-tuning (seed 000), resumable, the same code on one process or under torchrun.

Phases (each selectable):
  1. backbone + RPN + (context-aware) box head, the whole detector;
  2. the context encoder on its own copy of the backbone, trained on the image-level task the
     paper gives it ("capture object classes appearing in the entire image": multi-label
     presence, BCE), then copied back into the detector;
  3. context encoder + its FC layers (box head, predictor), backbone and RPN frozen.
The baseline arch has only phase 1. SGD (lr 0.004, momentum 0.9, wd 1e-5, batch 2), linear
warm-up then step decay. After every epoch: val mAP@0.5, ``last.pt`` (with optimizer and
scheduler state), ``best.pt`` when val mAP@0.5 improved. A re-run with the same work dir resumes
after the last finished epoch with the same optimizer state.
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
from torch.utils.data import DataLoader, Dataset, DistributedSampler, RandomSampler

from inference.detection.checkpoint import read_checkpoint, save_checkpoint
from inference.detection.context import context_parameters
from inference.detection.data import collate
from inference.detection.errors import DetectorError
from inference.detection.evaluate import compute_metrics, predict

ProgressFn = Callable[[float, str], None]
LogFn = Callable[[str], None]


@dataclass
class TrainConfig:
    """Training settings; saved in every checkpoint. Epoch counts are per phase."""

    phases: tuple[int, ...] = (1,)
    epochs: int = 12
    lr: float = 0.004
    momentum: float = 0.9
    weight_decay: float = 1e-5
    batch_size: int = 2
    warmup_iters: int = 100
    warmup_factor: float = 0.001
    lr_steps: tuple[int, ...] = (8, 11)  # epochs (within a phase) where lr *= gamma
    gamma: float = 0.1
    grad_clip: float | None = 10.0
    max_iters_per_epoch: int | None = None
    time_budget_s: float | None = None  # whole run; stops after the iteration that crosses it
    # Share of the budget each phase may use (cumulative deadlines); None: phases run in turn
    # until the whole budget is spent.
    phase_budget: tuple[float, ...] | None = None
    val_score_thresh: float = 0.5
    eval_every: int = 1
    seed: int = 0
    log_every: int = 10
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        known = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        for key in ("phases", "lr_steps", "phase_budget"):
            if key in known:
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
        return _ContextClassifier(model, num_classes)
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


def _lr_lambda(cfg: TrainConfig, iters_per_epoch: int) -> Callable[[int], float]:
    steps = [s * iters_per_epoch for s in cfg.lr_steps]

    def f(it: int) -> float:
        warm = 1.0
        if it < cfg.warmup_iters:
            alpha = it / max(cfg.warmup_iters, 1)
            warm = cfg.warmup_factor * (1 - alpha) + alpha
        return warm * cfg.gamma ** sum(it >= s for s in steps)

    return f


def _sync_buffers(module: nn.Module) -> None:
    """BN running stats differ per rank after the last forward; rank 0's are the model's."""
    if _rank()[1] > 1:
        for b in module.buffers():
            dist.broadcast(b.data, src=0)


def _agree(flag: bool, device: torch.device) -> bool:
    """All ranks take rank 0's decision (stop on time budget)."""
    if _rank()[1] == 1:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.broadcast(t, src=0)
    return bool(t.item())


def _deadline(cfg: TrainConfig, phase_index: int) -> float | None:
    """Seconds since the start by which this phase must end (None: no budget)."""
    if cfg.time_budget_s is None:
        return None
    if not cfg.phase_budget:
        return cfg.time_budget_s
    shares = list(cfg.phase_budget)[: len(cfg.phases)]
    total = sum(shares) or 1.0
    return cfg.time_budget_s * sum(shares[: phase_index + 1]) / total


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
    rank, world = _rank()
    is_main = rank == 0
    _check_phases(config.phases, build_config["arch"])
    work_dir = Path(work_dir)
    last_path, best_path = work_dir / "last.pt", work_dir / "best.pt"
    say = log if (log is not None and is_main) else (lambda _line: None)
    report = progress if progress is not None else (lambda _f, _m: None)
    device = _device()
    model.to(device)
    if not hasattr(model, "_hazardnav_frozen"):
        model._hazardnav_frozen = {n for n, p in model.named_parameters() if not p.requires_grad}

    state = {"phase_index": 0, "epoch": 0, "iteration": 0, "best_map50": -1.0, "history": [],
             "elapsed_s": 0.0, "eval_s": 0.0}
    resume = None
    if last_path.is_file():
        resume = read_checkpoint(last_path)
        model.load_state_dict(resume["state_dict"])
        state.update(resume["train_state"])
        if state["phase_index"] >= len(config.phases):
            say(f"{last_path}: training already finished; nothing to resume")
        else:
            say(f"resuming from {last_path}: phase {config.phases[state['phase_index']]},"
                f" {state['epoch']} epoch(s) of it done")

    total_epochs = len(config.phases) * config.epochs
    started = time.monotonic() - state["elapsed_s"]
    stopped = False
    while state["phase_index"] < len(config.phases) and not stopped:
        phase = config.phases[state["phase_index"]]
        module = _phase_module(model, phase, len(classes) + 1).to(device)
        if phase == 2 and resume is not None and "phase2_module" in resume:
            module.load_state_dict(resume["phase2_module"])
        params = [p for p in module.parameters() if p.requires_grad]
        optimizer = torch.optim.SGD(params, lr=config.lr, momentum=config.momentum,
                                    weight_decay=config.weight_decay)
        wrapped = module
        if world > 1:
            wrapped = nn.parallel.DistributedDataParallel(
                module, device_ids=[device.index] if device.type == "cuda" else None,
                find_unused_parameters=True)
        sampler = (DistributedSampler(train_set, world, rank, shuffle=True, seed=config.seed)
                   if world > 1 else None)
        generator = torch.Generator().manual_seed(config.seed)
        loader = DataLoader(
            train_set, batch_size=config.batch_size, collate_fn=collate, drop_last=world > 1,
            sampler=sampler or RandomSampler(train_set, generator=generator),
        )
        iters = len(loader) if config.max_iters_per_epoch is None else min(
            len(loader), config.max_iters_per_epoch)
        if iters == 0:
            raise DetectorError("the training set is empty (or smaller than one batch per rank)")
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _lr_lambda(config, iters))
        if resume is not None and resume["train_state"]["phase_index"] == state["phase_index"] \
                and "optimizer" in resume:
            optimizer.load_state_dict(resume["optimizer"])
            scheduler.load_state_dict(resume["scheduler"])
        resume = None

        deadline = _deadline(config, state["phase_index"])
        phase_over = False
        while state["epoch"] < config.epochs and not stopped and not phase_over:
            epoch = state["epoch"]
            if sampler is not None:
                sampler.set_epoch(epoch)
            # Every random draw of an epoch (order, augmentation, RPN/RoI sampling) is seeded by
            # its index, so a resumed run continues exactly as an uninterrupted one would.
            epoch_seed = config.seed * 100003 + state["phase_index"] * 1009 + epoch
            generator.manual_seed(epoch_seed)
            torch.manual_seed(epoch_seed + 17 * rank)
            if hasattr(train_set, "set_epoch"):
                train_set.set_epoch(state["phase_index"] * 1000 + epoch)
            _set_train_mode(module, model, phase)
            losses_sum, n = 0.0, 0
            for i, (images, targets) in enumerate(loader):
                if i >= iters:
                    break
                images = [im.to(device, non_blocking=True) for im in images]
                targets = [{k: v.to(device) for k, v in t.items() if k in ("boxes", "labels")}
                           for t in targets]
                loss_dict = wrapped(images, targets)
                loss = sum(loss_dict.values())
                if not math.isfinite(loss.item()):
                    raise DetectorError(
                        f"loss became {float(loss)} at phase {phase} epoch {epoch + 1} iteration"
                        f" {i + 1}: lower the learning rate")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if config.grad_clip:
                    torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
                optimizer.step()
                scheduler.step()
                state["iteration"] += 1
                losses_sum += loss.item()
                n += 1
                if (i + 1) % config.log_every == 0 or i == 0:
                    parts = " ".join(f"{k} {v.item():.4f}" for k, v in loss_dict.items())
                    say(f"phase {phase} epoch {epoch + 1} iter {i + 1}/{iters}"
                        f" loss {loss.item():.4f} ({parts}) lr {scheduler.get_last_lr()[0]:.5f}")
                done = (state["phase_index"] * config.epochs + epoch + (i + 1) / iters)
                report(min(done / total_epochs, 0.999),
                       f"phase {phase} epoch {epoch + 1}/{config.epochs} loss {loss.item():.3f}")
                # The budget counts training time only: validation is not charged to it, so arms
                # with more phases (more validations) get the same optimisation time.
                trained_s = time.monotonic() - started - state["eval_s"]
                over = deadline is not None and trained_s > deadline
                if _agree(over, device):
                    if state["phase_index"] == len(config.phases) - 1 or \
                            deadline >= (config.time_budget_s or math.inf):
                        stopped = True
                    else:
                        phase_over = True
                    break
            if phase == 2:
                model.roi_heads.context_encoder.load_state_dict(module.encoder.state_dict())
            _sync_buffers(module)
            state["epoch"] = epoch + 1
            record: dict[str, Any] = {"phase": phase, "epoch": epoch + 1,
                                      "loss": losses_sum / max(n, 1), "iterations": n,
                                      "lr": scheduler.get_last_lr()[0]}
            if val_set is not None and is_main and (
                    (epoch + 1) % config.eval_every == 0 or stopped or epoch + 1 == config.epochs):
                eval_start = time.monotonic()
                gts, preds, ips = predict(model, val_set, batch_size=config.batch_size)
                val = compute_metrics(gts, preds, classes, score_thresh=config.val_score_thresh,
                                      by_occlusion=False)
                record.update(val_map50=val["map50"], val_map=val["map"],
                              val_recall=val["recall"], val_precision=val["precision"],
                              val_images_per_s=ips)
                state["eval_s"] += time.monotonic() - eval_start
            state["history"].append(record)
            state["elapsed_s"] = time.monotonic() - started
            epoch_done = state["epoch"] >= config.epochs or phase_over
            next_state = dict(state)
            if epoch_done:
                next_state.update(phase_index=state["phase_index"] + 1, epoch=0)
            if is_main:
                vm = record.get("val_map50")
                improved = vm is not None and not math.isnan(vm) and vm > state["best_map50"]
                if improved:
                    state["best_map50"] = next_state["best_map50"] = vm
                metrics = {k: v for k, v in record.items() if k.startswith("val_")}
                extra: dict[str, Any] = {"train_state": next_state, "training": config.to_dict()}
                if not epoch_done:
                    extra.update(optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict())
                    if phase == 2:
                        extra["phase2_module"] = module.state_dict()
                if improved:
                    save_checkpoint(best_path, model, classes=classes, config=build_config,
                                    metrics=metrics, training=config.to_dict(),
                                    train_state=next_state)
                save_checkpoint(last_path, model, classes=classes, config=build_config,
                                metrics=metrics, **extra)
                val_txt = (f" val mAP@0.5 {vm:.4f}" if vm is not None else "")
                say(f"phase {phase} epoch {epoch + 1} done: mean loss {record['loss']:.4f}"
                    f"{val_txt}{' (best)' if improved else ''}")
            state.update(next_state)
            if world > 1:
                dist.barrier()
            if epoch_done:
                break
        if phase == 2:
            model.roi_heads.context_encoder.load_state_dict(module.encoder.state_dict())
    for p in model.parameters():
        p.requires_grad_(True)
    _respect_frozen_backbone(model)
    report(1.0, "training finished" + (" (time budget reached)" if stopped else ""))
    return {
        "best_map50": state["best_map50"] if state["best_map50"] >= 0 else None,
        "best_checkpoint": str(best_path) if best_path.is_file() else None,
        "last_checkpoint": str(last_path),
        "history": state["history"],
        "iterations": state["iteration"],
        "stopped_by_budget": stopped,
        "elapsed_s": state["elapsed_s"],
    }
