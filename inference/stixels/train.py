"""Training StixelNet with the PL-loss: Adam on band-shifted samples, periodic validation,
checkpoints that let a killed job resume where it stopped.

Checkpoints are plain `torch.save` dicts (like the detector's): state_dict, config, arch,
task, optimizer state, iteration, the sampler's RNG state, best metric and history. `last.pt`
in the work folder is rewritten atomically every `checkpoint_every` iterations; `best.pt` holds
the weights chosen on the validation split (`TrainSettings.select`: by default the lowest val
MSE among checkpoints within 1 point of the best val within-4px fraction). They hold only
tensors and plain values and load with `weights_only=True` (`inference.safe_load`): loading
never runs code from the file.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from inference.safe_load import safe_load
from inference.stixels.data import StixelData, floor_only, sample_frames, sample_free
from inference.stixels.evaluate import evaluate_model
from inference.stixels.loss import pl_loss
from inference.stixels.model import StixelConfig, StixelError, StixelNet

ARCH = "stixelnet"
SELECTIONS = ("within", "mse_near_best")


@dataclass(frozen=True)
class TrainSettings:
    """iterations of `batch_size` band-shifted stripes; Adam with `lr` (Macias-Garcia et al.: 5.25e-5 over
    20,000 iterations of 64; a larger rate suits the short CPU budgets here)."""

    iterations: int = 3000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    lr_drop_at: float = 0.7  # fraction of iterations after which lr is divided by 10
    eval_every: int = 500
    checkpoint_every: int = 250
    seed: int = 0
    threads: int = 0  # torch threads; 0 = leave torch's default
    # Optional, beyond Macias-Garcia et al.: the PL-loss only sees stripes with an obstacle, so nothing
    # teaches the network to say "free". With free_weight > 0, free_fraction of each batch are
    # floor-only bands (band-shifted below the foot, or free stripes) trained towards a flat
    # softmax (cross-entropy to uniform), so their best bin stays under the threshold.
    free_weight: float = 0.0
    free_fraction: float = 0.25
    # keep every validated model as snap_<iteration>.pt in the work folder (for studying how
    # the metrics move between checkpoints; best.pt and last.pt are written either way)
    keep_snapshots: bool = False
    # how best.pt is chosen on the val split. "within": the highest within-4-px fraction (ties
    # to the later). "mse_near_best": the lowest val MSE among the checkpoints whose within is
    # at most `select_margin` below the best within of the run: the goal has two numbers, and
    # between checkpoints that are about as often right, the one whose misses are smaller is
    # better (gross misses dominate the MSE; within alone does not see how far off a miss is).
    select: str = "mse_near_best"
    select_margin: float = 0.01
    # Augmentation beyond the band shift, both physically valid for a stixel label:
    # mirror: each sample's window is mirrored left-right with probability 1/2. A stripe's
    # window is symmetric about the stripe (context on both sides) and its label is the
    # largest contact row over its columns, which mirroring does not change, so the mirrored
    # window is exactly the window of the mirrored scene with the same label.
    # photometric: per-sample colour gain and offset (+-`photometric` of full scale) and a
    # common gain, clipped to the pixel range: a contact row does not depend on lighting or
    # surface colour, so the network must not key on the colours of the training worlds' floors.
    mirror: bool = False
    photometric: float = 0.0
    # sampling weight of stripes whose obstacle covers the bottom row (`StixelData.sample_shifted`)
    bottom_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.select not in SELECTIONS:
            raise StixelError(f"select must be one of {', '.join(SELECTIONS)}, got {self.select!r}")


@dataclass
class TrainResult:
    best_path: Path
    last_path: Path
    metrics: dict
    history: list[dict] = field(default_factory=list)
    iterations: int = 0
    resumed_from: int = 0


def near_best(history: list[dict], margin: float) -> list[dict]:
    """Validation entries whose within is at most `margin` below the best within of them."""
    done = [h for h in history if h.get("within") is not None]
    if not done:
        return []
    top = max(h["within"] for h in done)
    return [h for h in done if h["within"] >= top - margin - 1e-12]


def pick_near_best(history: list[dict], margin: float, cap: bool = True) -> tuple[float, dict]:
    """(best within, chosen entry) of the "mse_near_best" rule: among `near_best` entries the
    lowest val MSE (an entry with no MSE, all called free, counts as infinite), ties to the
    later iteration. cap=False: `history` is already the candidates."""
    cands = near_best(history, margin) if cap else [h for h in history if h.get("within") is not None]
    if not cands:
        raise StixelError("no validated checkpoint to choose from")
    pick = min(cands, key=lambda h: (np.inf if h.get("mse_px2") is None else h["mse_px2"], -h["iteration"]))
    return max(h["within"] for h in cands), pick


def _draws(n: int, rng: np.random.Generator, settings: TrainSettings) -> dict:
    """The random draws of `augment` for n samples (none when both augmentations are off)."""
    d: dict = {}
    if settings.mirror:
        d["flip"] = torch.from_numpy(rng.random(n) < 0.5)
    a = settings.photometric
    if a > 0:
        d["gain"] = 1.0 + a * torch.from_numpy(rng.uniform(-1, 1, (n, 1, 1, 1)).astype(np.float32))
        d["cgain"] = 1.0 + 0.5 * a * torch.from_numpy(rng.uniform(-1, 1, (n, 3, 1, 1)).astype(np.float32))
        d["off"] = 0.5 * a * torch.from_numpy(rng.uniform(-1, 1, (n, 3, 1, 1)).astype(np.float32))
    return d


def _apply(x: torch.Tensor, d: dict, group: int = 1) -> torch.Tensor:
    def per(t: torch.Tensor) -> torch.Tensor:
        return t.repeat_interleave(group, dim=0) if group > 1 else t

    if "flip" in d:
        x = torch.where(per(d["flip"])[:, None, None, None], x.flip(3), x)
    if "gain" in d:
        rgb = ((x[:, :3] + 0.5) * per(d["gain"]) * per(d["cgain"]) + per(d["off"]) - 0.5).clamp_(-0.5, 0.5)
        # lighting changes the colours, not a depth channel (`StixelConfig.depth_input`)
        x = rgb if x.shape[1] == 3 else torch.cat([rgb, x[:, 3:]], dim=1)
    return x.contiguous(memory_format=torch.channels_last)


def augment(x: torch.Tensor, rng: np.random.Generator, settings: TrainSettings, group: int = 1) -> torch.Tensor:
    """The `mirror` and `photometric` augmentations of `settings` on a batch (B, 3, rows,
    cols) in [-0.5, 0.5]; the batch unchanged (and no random draw) when both are off, so
    runs without them are the same as before they existed. group > 1: the batch is whole
    frames of `group` stripes (frame-context training) and each draw is per frame, so a frame
    stays one scene: mirrored as a whole (every stripe flipped; the frame vector does not
    depend on the stripes' order, so this is the mirrored frame) and lit alike."""
    return _apply(x, _draws(x.shape[0] // group, rng, settings), group)


def augment_pair(x: torch.Tensor, band: torch.Tensor, rng: np.random.Generator, settings: TrainSettings
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """`augment` of a per-stripe batch and of each sample's whole band (the "band" frame
    encoder's input) with the same draws: a mirrored sample's band is mirrored too, and both
    are lit alike, so the pair still shows one scene."""
    d = _draws(x.shape[0], rng, settings)
    return _apply(x, d), _apply(band, d)


def save_checkpoint(path: Path, payload: dict) -> None:
    """Write atomically: a crash mid-write must not leave a truncated checkpoint to resume."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> tuple[StixelNet, dict]:
    """A StixelNet and the checkpoint dict it came from; refuses files that are not ours."""
    p = Path(path)
    if not p.is_file():
        raise StixelError(f"{p}: checkpoint not found")
    ckpt = safe_load(p, "StixelNet checkpoint", StixelError)
    if not isinstance(ckpt, dict) or ckpt.get("arch") != ARCH or "state_dict" not in ckpt:
        raise StixelError(f"{p}: not a StixelNet checkpoint (arch {ckpt.get('arch') if isinstance(ckpt, dict) else '?'})")
    # checkpoints from before `context_cols` existed saw the stripe alone; those from before
    # `frame_context` have no key and load with it off (its default 0), and those from before
    # `frame_encoder` used the first design, the stripes' own conv maps; those from before
    # `depth_input` are RGB models, its default "none"
    model = StixelNet(StixelConfig.from_dict({"context_cols": 0, "frame_encoder": "stripes", **ckpt["config"]}))
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model, ckpt


def _payload(model: StixelNet, opt, it: int, rng: np.random.Generator, best: dict, history: list,
             settings: TrainSettings, metrics: dict | None) -> dict:
    return {
        "arch": ARCH,
        "task": "stixels",
        "config": model.config.to_dict(),
        "state_dict": {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()},
        "optimizer": opt.state_dict(),
        "iteration": it,
        "rng": rng.bit_generator.state,
        "torch_rng": torch.get_rng_state(),
        "best": best,
        "history": history,
        "train_settings": asdict(settings),
        "metrics": metrics or {},
        "saved": time.time(),
    }


def train_stixelnet(
    train: StixelData,
    val: StixelData | None,
    work_dir: str | Path,
    settings: TrainSettings | None = None,
    config: StixelConfig | None = None,
    init_state: dict | None = None,
    progress: Callable[[float, str], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Train (or resume, when work_dir/last.pt exists) and return the best checkpoint.

    `init_state` (a state_dict) starts from earlier weights: the fine-tune case.
    """
    s = settings or TrainSettings()
    cfg = config or train.config
    if cfg.depth_input != train.config.depth_input:
        raise StixelError(f"the model's depth_input is {cfg.depth_input!r} but the training data were loaded with "
                          f"{train.config.depth_input!r}: load them with the model's config")
    if s.threads:
        torch.set_num_threads(s.threads)
    if cfg.frame_context:
        # flush subnormal floats to zero: a few thousand iterations in, the frame-context
        # network's backward pass runs ~10x slower on subnormals (CPU microcode assists);
        # only with the setting on, so the off model trains bit for bit as before
        torch.set_flush_denormal(True)
        try:
            return _train(train, val, work_dir, s, cfg, init_state, progress, log)
        finally:
            torch.set_flush_denormal(False)
    return _train(train, val, work_dir, s, cfg, init_state, progress, log)


def _train(train: StixelData, val: StixelData | None, work_dir: str | Path, s: TrainSettings, cfg: StixelConfig,
           init_state: dict | None, progress: Callable[[float, str], None] | None,
           log: Callable[[str], None] | None) -> TrainResult:
    """`train_stixelnet`'s loop, with its settings resolved."""
    wd = Path(work_dir)
    wd.mkdir(parents=True, exist_ok=True)
    last_path, best_path = wd / "last.pt", wd / "best.pt"
    torch.manual_seed(s.seed)
    model = StixelNet(cfg).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=s.lr, weight_decay=s.weight_decay)
    rng = np.random.default_rng(s.seed)
    best: dict[str, Any] = {"within": -1.0, "iteration": 0}
    start, history = 0, []
    if last_path.is_file():
        ck = safe_load(last_path, "StixelNet checkpoint", StixelError)
        model.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        rng.bit_generator.state = ck["rng"]
        if "torch_rng" in ck:
            torch.set_rng_state(ck["torch_rng"])
        start, best, history = int(ck["iteration"]), ck["best"], list(ck["history"])
        if log:
            log(f"resuming from iteration {start} ({last_path})")
    elif init_state is not None:
        model.load_state_dict(init_state)
    centres = torch.tensor(cfg.bin_rows(), dtype=torch.float32)
    drop_at = int(s.lr_drop_at * s.iterations)

    def set_lr(it: int) -> None:
        for g in opt.param_groups:
            g["lr"] = s.lr * (0.1 if it >= drop_at else 1.0)

    def _select_near_best(it: int, m: dict) -> None:
        """Keep every checkpoint within `select_margin` of the best val within so far (as
        cand_<it>.pt; a later, better one can push it out) and make best.pt the pick of
        `pick_near_best` among them. The pick depends on the history alone, so a killed and
        resumed run agrees with a straight one."""
        keep = {h["iteration"] for h in near_best(history, s.select_margin)}
        have = {it} & keep
        for f in wd.glob("cand_*.pt"):
            k = int(f.stem.split("_")[1])
            if k in keep:
                have.add(k)
            elif k != it:
                f.unlink()
        if not have:  # only after resuming a run begun under the other rule: keep its best.pt
            return
        _, pick = pick_near_best([h for h in history if h["iteration"] in have], s.select_margin, cap=False)
        top = max(h["within"] for h in history if h.get("within") is not None)
        changed = best.get("iteration") != pick["iteration"] or not best_path.is_file()
        best.update(within=top, iteration=pick["iteration"], mse_px2=pick.get("mse_px2"),
                    select=s.select, margin=s.select_margin)
        if it in keep:
            save_checkpoint(wd / f"cand_{it}.pt", _payload(model, opt, it, rng, best, history, s, m))
        if changed:
            shutil.copyfile(wd / f"cand_{pick['iteration']}.pt", best_path)

    def validate(it: int) -> dict:
        m = evaluate_model(model, val) if val is not None and len(val) else {}
        model.train()
        entry = {"iteration": it, "loss": running, **{k: m.get(k) for k in ("within", "mse_px2", "missed", "false_alarm")}}
        history.append(entry)
        score = m.get("within")
        if score is None:
            score = -running  # no validation set: keep the latest (lowest-loss) weights
        if s.keep_snapshots:
            save_checkpoint(wd / f"snap_{it}.pt", _payload(model, opt, it, rng, best, history, s, m))
        if s.select == "mse_near_best" and m.get("within") is not None:
            _select_near_best(it, m)
        elif score >= best["within"]:
            best.update(within=score, iteration=it)
            save_checkpoint(best_path, _payload(model, opt, it, rng, best, history, s, m))
        if log:
            log(f"iter {it}: loss {running:.4f} val within4 {m.get('within')} mse {m.get('mse_px2')}")
        return m

    def frame_loss() -> torch.Tensor:
        """One batch of whole frames (frame_context on): batch_size // n_stripes frames (at
        least one), one band shift per frame (`sample_frames`); PL-loss on the stripes whose
        foot is in the band, the free term on those whose band is floor only."""
        ii, ss, tops = sample_frames(train, max(1, s.batch_size // cfg.n_stripes), rng, s.bottom_weight)
        y = train.targets(ii, ss, tops)
        logits = model(augment(train.batch(ii, ss, tops), rng, s, group=cfg.n_stripes))
        loss = pl_loss(logits, y, centres)
        if s.free_weight > 0:
            free = torch.from_numpy(floor_only(train, ii, ss, tops))
            if bool(free.any()):
                loss = loss - s.free_weight * torch.log_softmax(logits[free], dim=1).mean()
        return loss

    model.train()
    running = float("nan")
    for it in range(start, s.iterations):
        set_lr(it)
        if cfg.frames_in_batch:
            loss = frame_loss()
        else:
            n_free = int(round(s.batch_size * s.free_fraction)) if s.free_weight > 0 else 0
            ii, ss, tops = train.sample_shifted(s.batch_size - n_free, rng, s.bottom_weight)
            y = train.targets(ii, ss, tops)
            if n_free:
                fi, fs, ft = sample_free(train, n_free, rng)
                ii, ss, tops = np.concatenate([ii, fi]), np.concatenate([ss, fs]), np.concatenate([tops, ft])
            x = train.batch(ii, ss, tops)
            if cfg.uses_band:  # each sample's own frame at its own shift, augmented alike
                x, band = augment_pair(x, train.bands(ii, tops), rng, s)
                logits = model(x, band)
            else:
                logits = model(augment(x, rng, s))
            loss = pl_loss(logits[: len(y)], y, centres)
            if n_free and len(ii) > len(y):
                loss = loss - s.free_weight * torch.log_softmax(logits[len(y):], dim=1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        lv = float(loss.detach())
        running = lv if not np.isfinite(running) else 0.95 * running + 0.05 * lv
        done = it + 1
        if done % s.eval_every == 0 or done == s.iterations:
            validate(done)
        if done % s.checkpoint_every == 0 or done == s.iterations:
            save_checkpoint(last_path, _payload(model, opt, done, rng, best, history, s, None))
        if progress and (done % 10 == 0 or done == s.iterations):
            progress(done / s.iterations, f"iteration {done}/{s.iterations} loss {running:.3f}")
    for f in wd.glob("cand_*.pt"):  # best.pt holds the pick
        f.unlink()
    if not best_path.is_file():  # resumed after the end: nothing new was saved
        save_checkpoint(best_path, _payload(model, opt, s.iterations, rng, best, history, s, None))
    best_model, ck = load_checkpoint(best_path)
    metrics = evaluate_model(best_model, val) if val is not None and len(val) else {}
    return TrainResult(best_path, last_path, metrics, history, s.iterations, start)
