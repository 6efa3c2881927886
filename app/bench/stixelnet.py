"""StixelNet inference benchmark: all 32 stripes of a 640x480 frame in one batch.

Measures ms per frame (crop, halve, cut with each stripe's context columns, forward, softmax,
decode) single-threaded and with
torch's default threads, for the network sizes of `hazardnav experiment stixels` (the
docs/experiments.md table's model with its depth channel, `depth_input="floor_ratio"`, computed from the frame's
depth each time: what the target is about), for that network on RGB alone and for the config
defaults, and prints frames/s.
Target: <= 10 ms per frame on this CPU. Baseline in the same run: the default network fed
stripes one at a time in a Python loop (what "every stripe through the network in one batch"
avoids); `ratio` = batched / per-stripe time for that same network, 1 thread.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch

from inference.camera import CameraMount, Intrinsics
from inference.stixels.model import StixelConfig, StixelNet, decode, frame_to_stripes, predict_rows


def _time(fn, reps: int) -> tuple[float, float]:
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)) * 1e3, float(np.min(ts)) * 1e3


def experiment_config() -> StixelConfig:
    """The sizes and readout `hazardnav experiment stixels` trains by default."""
    from app.cli.perception import EXPERIMENT

    f = [int(v) for v in EXPERIMENT["filters"].split(",")]
    return StixelConfig(conv=((f[0], 3), (f[1], 3)), fc=tuple(int(v) for v in EXPERIMENT["fc"].split(",")),
                        readout=EXPERIMENT["readout"], context_cols=EXPERIMENT["context_cols"],
                        depth_input=EXPERIMENT["depth_input"])


def _depth_frame() -> tuple[np.ndarray, CameraMount, Intrinsics]:
    """A depth image (metres) of a floor with an upright wall 3 m ahead, from a 0.6 m high
    camera pitched 10 degrees down: what a depth-input model reads each frame."""
    from inference.camera import floor_points

    intr, mount = Intrinsics.d435i(), CameraMount(height=0.6, pitch=np.deg2rad(10.0))
    v, u = np.mgrid[0:480, 0:640].astype(float)
    z = floor_points(intr, mount, u.ravel(), v.ravel())[:, 2].reshape(480, 640)
    wall = 3.0 / np.cos(np.deg2rad(10.0))  # a rough face: depth along the axis, capped
    z = np.where(np.isfinite(z), np.minimum(z, wall), wall).astype(np.float32)
    return z, mount, intr


def run(full: bool = False) -> dict:
    torch.manual_seed(0)
    frame = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth, mount, intr = _depth_frame()
    reps = 200 if full else 40
    default_threads = torch.get_num_threads()
    arms = {"experiment": StixelNet(experiment_config()).eval(),
            "experiment_rgb": StixelNet(replace(experiment_config(), depth_input="none")).eval(),
            "default": StixelNet(StixelConfig()).eval()}
    rows = []
    out: dict = {"stripes": StixelConfig().n_stripes, "input": list(experiment_config().input_size)}
    for name, model in arms.items():
        cfg = model.config
        out[f"params_{name}"] = sum(p.numel() for p in model.parameters())
        for threads in sorted({1, default_threads}):
            torch.set_num_threads(threads)
            med, mn = _time(lambda m=model: predict_rows(m, frame, depth=depth, mount=mount, intrinsics=intr), reps)
            what = f"{name} conv {[c[0] for c in cfg.conv]} fc {list(cfg.fc)}"
            rows.append((what + (" + floor ratio" if cfg.depth_input != "none" else "") + f", {threads} thr", med, mn))
            out[f"ms_{name}_{threads}t"] = med
            out[f"min_ms_{name}_{threads}t"] = mn
    base = arms["default"]
    bcfg = base.config

    @torch.no_grad()
    def per_stripe() -> None:
        x = frame_to_stripes(frame, bcfg).contiguous(memory_format=torch.channels_last)
        probs = torch.cat([torch.softmax(base(x[i : i + 1]), 1) for i in range(len(x))])
        decode(probs.numpy(), bcfg)

    torch.set_num_threads(1)
    b_med, b_min = _time(per_stripe, max(5, reps // 4))
    rows.append(("baseline: default, one stripe per forward, 1 thr", b_med, b_min))
    torch.set_num_threads(default_threads)
    best = min(out[f"ms_experiment_{t}t"] for t in sorted({1, default_threads}))
    best_default = min(out[f"ms_default_{t}t"] for t in sorted({1, default_threads}))
    print(f"StixelNet benchmark: {out['stripes']} stripes of {out['input']} per 640x480 frame; parameters "
          f"experiment {out['params_experiment']}, default {out['params_default']}")
    print(f"{'arm':52s} {'median ms':>10s} {'min ms':>8s} {'frames/s':>9s}")
    for name, med, mn in rows:
        print(f"{name:52s} {med:10.2f} {mn:8.2f} {1000 / med:9.1f}")
    print(f"target <= 10 ms per frame (experiment model): {'met' if best <= 10 else 'NOT met'} (best {best:.2f} ms)")
    out.update({
        "ms_per_frame": best, "frames_per_s": 1000.0 / best, "ms_per_frame_default": best_default,
        "target_ms": 10.0, "baseline": "default network, one stripe per forward (1 thread)", "baseline_ms": b_med,
        "ratio": out["ms_default_1t"] / b_med,
    })
    return out
