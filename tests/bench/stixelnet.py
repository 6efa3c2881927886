"""StixelNet inference benchmark: all 32 stripes of a 640x480 frame in one batch.

Measures ms per frame (crop, halve, cut, forward, softmax, decode) for the default network,
single-threaded and with torch's default threads, and prints frames/s. Target: <= 10 ms per
frame on this CPU. Baseline in the same run: the same network and weights fed stripes one at a
time in a Python loop (what "every stripe through the network in one batch" avoids);
`ratio` = batched / per-stripe time.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from inference.stixels.model import StixelConfig, StixelNet, decode, frame_to_stripes, predict_rows


def _time(fn, reps: int) -> tuple[float, float]:
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)) * 1e3, float(np.min(ts)) * 1e3


def run(full: bool = False) -> dict:
    torch.manual_seed(0)
    cfg = StixelConfig()
    model = StixelNet(cfg).eval()
    frame = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    reps = 200 if full else 40
    default_threads = torch.get_num_threads()

    @torch.no_grad()
    def per_stripe() -> None:
        x = frame_to_stripes(frame, cfg).contiguous(memory_format=torch.channels_last)
        probs = torch.cat([torch.softmax(model(x[i : i + 1]), 1) for i in range(len(x))])
        decode(probs.numpy(), cfg)

    rows = []
    out: dict = {"stripes": cfg.n_stripes, "input": list(cfg.input_size),
                 "params": sum(p.numel() for p in model.parameters())}
    for threads in sorted({1, default_threads}):
        torch.set_num_threads(threads)
        med, mn = _time(lambda: predict_rows(model, frame), reps)
        rows.append((f"batched, {threads} thread(s)", med, mn))
        out[f"ms_{threads}t"] = med
        out[f"min_ms_{threads}t"] = mn
    torch.set_num_threads(1)
    b_med, b_min = _time(per_stripe, max(5, reps // 4))
    rows.append(("baseline: one stripe per forward, 1 thread", b_med, b_min))
    torch.set_num_threads(default_threads)
    best = min(out[f"ms_{t}t"] for t in sorted({1, default_threads}))
    print(f"StixelNet benchmark: {cfg.n_stripes} stripes of {cfg.input_size} per 640x480 frame, "
          f"{out['params']} parameters")
    print(f"{'arm':44s} {'median ms':>10s} {'min ms':>8s} {'frames/s':>9s}")
    for name, med, mn in rows:
        print(f"{name:44s} {med:10.2f} {mn:8.2f} {1000 / med:9.1f}")
    print(f"target <= 10 ms per frame: {'met' if best <= 10 else 'NOT met'} (best {best:.2f} ms)")
    out.update({
        "ms_per_frame": best, "frames_per_s": 1000.0 / best, "target_ms": 10.0,
        "baseline": "one stripe per forward (1 thread)", "baseline_ms": b_med,
        "ratio": out["ms_1t"] / b_med,
    })
    return out
