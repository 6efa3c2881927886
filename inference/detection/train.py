"""Phased fine-tuning of Jia et al., "Context-Aware Multi-Level Information Fusion": resumable
at any step, one process or under torchrun. Settings and lr schedule: ``schedule.py``; what
each phase trains: ``phases.py``.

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

import functools
import math
import os
import time
from collections.abc import Callable, Sequence, Sized
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset

from inference.detection.checkpoint import plain, read_checkpoint, save_checkpoint
from inference.detection.data import collate
from inference.detection.errors import DetectorError
from inference.detection.evaluate import compute_metrics, predict
from inference.detection.mask_head import has_mask_head
from inference.detection.phases import (
    ContextClassifier,
    check_phases,
    context_heads,
    phase_module,
    record_frozen,
    restore_trainable,
    set_train_mode,
)
from inference.detection.schedule import (
    PHASE_SHARE,
    TrainConfig,
    epoch_order,
    lr_factor,
    phase_shares,
)

ProgressFn = Callable[[float, str], None]
LogFn = Callable[[str], None]
__all__ = ["PHASE_SHARE", "TrainConfig", "lr_factor", "phase_shares", "train"]


def _rank() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _device() -> torch.device:
    """cuda:<local rank> when a GPU is there (nccl under torchrun), else the CPU (gloo)."""
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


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


class _Run:
    """One training run's mutable state and the steps that change it."""

    def __init__(self, model: nn.Module, train_set: Dataset, val_set: Dataset | None,
                 classes: Sequence[str], build_config: dict, cfg: TrainConfig, work_dir: Path,
                 progress: ProgressFn | None, log: LogFn | None) -> None:
        self.rank, self.world = _rank()
        self.main = self.rank == 0
        self.model, self.train_set, self.val_set = model, train_set, val_set
        if not isinstance(train_set, Sized):
            raise DetectorError("the training set must be a map-style dataset (with a length)")
        self.n_train = len(train_set)
        self.classes, self.build, self.cfg = list(classes), build_config, cfg
        self.last_path, self.best_path = work_dir / "last.pt", work_dir / "best.pt"
        self.say = log if (log is not None and self.main) else (lambda _line: None)
        self.report = progress if progress is not None else (lambda _f, _m: None)
        self.device = _device()
        # What a training step passes to the model (masks only to a model with a mask head).
        self.target_keys = ("boxes", "labels", "masks", "has_mask") if has_mask_head(model) \
            else ("boxes", "labels")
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
        per_rank = len(epoch_order(self.n_train, 0, self.rank, self.world,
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
        module = phase_module(self.model, phase, len(self.classes) + 1).to(self.device)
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
            self._copy_back(module)
        self.state.update(self.advanced())

    def _copy_back(self, module: nn.Module) -> None:
        """Phase 2 trained a copy of the context encoder: put its weights into the model."""
        assert isinstance(module, ContextClassifier)
        context_heads(self.model).context_encoder.load_state_dict(module.encoder.state_dict())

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
        order = epoch_order(self.n_train, epoch_seed, self.rank, self.world,
                             cfg.batch_size)[s["batch"] * cfg.batch_size:]
        loader = DataLoader(self.train_set, batch_size=cfg.batch_size, sampler=order,
                            collate_fn=collate, drop_last=self.world > 1)
        set_train_mode(ctx["module"], self.model, phase)
        for images, targets in loader:
            if s["batch"] >= iters:
                break
            self.step(ctx, images, targets)
            if self.phase_done(iters):
                break
            if self.shares is not None and self.val_due(iters):
                self.checkpoint(ctx, validate=True)
                set_train_mode(ctx["module"], self.model, phase)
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
        targets = [{k: v.to(self.device) for k, v in t.items() if k in self.target_keys}
                   for t in targets]
        loss_dict = ctx["wrapped"](images, targets)
        loss = functools.reduce(torch.add, loss_dict.values())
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
            self._copy_back(ctx["module"])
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
            gts, preds, ips = predict(self.model, self.val_set, batch_size=cfg.batch_size,
                                      masks=False)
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
        restore_trainable(self.model)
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
    check_phases(config.phases, build_config["arch"])
    work_dir = Path(work_dir)
    run = _Run(model, train_set, val_set, classes, build_config, config, work_dir, progress, log)
    model.to(run.device)
    record_frozen(model)
    run.load_resume()
    return run.run()
