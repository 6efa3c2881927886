"""`hazardnav bench backbones`: every backbone at its default input size, as a user gets it.

The context Faster R-CNN (the default arch) on each backbone with the builder's defaults:
efficientnet_lite0 pretrained (frozen batch norm, stem and first stages frozen), the torchvision
backbones from random init (every layer trained, as `train` does without --backbone-weights).
Measured in one run, so the rows compare: detection time of one 640x480 frame (test-time
settings, median after a warm-up, frozen norms folded as `eval` and `detect` load a model)
and the training step time per image (batch 2, the SGD
step included). `ratio` = MobileNet-V3's train step per image / Lite0's (the baseline named
in [realdet]: above 1 means Lite0 trains faster per image).
"""

from __future__ import annotations

import statistics
import time

import torch


def _images(size: tuple[int, int], n: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return [torch.rand(3, size[1], size[0], generator=g) for _ in range(n)]


def _targets(n: int) -> list[dict]:
    boxes = torch.tensor([[100.0, 80.0, 220.0, 400.0], [400.0, 50.0, 600.0, 300.0]])
    return [{"boxes": boxes, "labels": torch.tensor([1, 2])} for _ in range(n)]


def _row(backbone: str, reps: int, steps: int) -> dict:
    from inference.detection.builders import DEFAULT_MIN_SIZE, build_detector
    from inference.detection.fold import fold_frozen_batchnorm

    torch.manual_seed(0)
    model = build_detector(arch="context", backbone=backbone, num_classes=9)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=1e-3, momentum=0.9)
    batch, targets = _images((640, 480), 2), _targets(2)
    step_times = []
    for k in range(steps + 1):
        t0 = time.perf_counter()
        loss = sum(model(batch, targets).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        if k:  # the first step warms up (allocations, channels_last conversions)
            step_times.append(time.perf_counter() - t0)
    # detection as eval / detect / the Live map run it: loaded for inference (frozen norms folded)
    model.eval()
    fold_frozen_batchnorm(model)
    frame = _images((640, 480), 1)
    with torch.inference_mode():
        model(frame)
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            model(frame)
            times.append(time.perf_counter() - t0)
    trained = sum(p.numel() for p in params) / 1e6
    return {"backbone": backbone, "size": DEFAULT_MIN_SIZE[backbone],
            "pretrained": backbone == "efficientnet_lite0",
            "detect_ms": statistics.median(times) * 1000,
            "train_ms_per_image": statistics.median(step_times) * 1000 / len(batch),
            "trained_params_m": trained}


def run(full: bool = False) -> dict:
    from inference.detection.builders import BACKBONES

    reps, steps = (9, 6) if full else (4, 2)
    rows = [_row(b, reps, steps) for b in BACKBONES]
    print(f"context Faster R-CNN, 640x480 frames, {torch.get_num_threads()} threads")
    print(f"{'backbone':<20}{'px':>5}{'init':>10}{'detect ms':>11}{'img/s':>7}"
          f"{'train ms/img':>14}{'trained M':>11}")
    for r in rows:
        print(f"{r['backbone']:<20}{r['size']:>5}{'ImageNet' if r['pretrained'] else 'random':>10}"
              f"{r['detect_ms']:>11.0f}{1000 / r['detect_ms']:>7.1f}"
              f"{r['train_ms_per_image']:>14.0f}{r['trained_params_m']:>11.1f}")
    by = {r["backbone"]: r for r in rows}
    lite, mob = by["efficientnet_lite0"], by["mobilenet_v3"]
    return {
        "rows": [{k: (round(v, 2) if isinstance(v, float) else v) for k, v in r.items()}
                 for r in rows],
        "baseline": "mobilenet_v3 (320 px, random init) train step per image",
        "ratio": round(mob["train_ms_per_image"] / lite["train_ms_per_image"], 3),
        "lite0_detect_ms": round(lite["detect_ms"], 1),
        "lite0_train_ms_per_image": round(lite["train_ms_per_image"], 1),
    }
