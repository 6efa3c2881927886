"""Context vs baseline Faster R-CNN inference time, and the fast preset's frames/s.

Both arms share backbone, input, proposal count and (copied) weights, so the proposals and the
detections they post-process are the same; only the context encoder and the FC split differ.
Arms are alternated, medians of several runs. Default: MobileNet-v3 at 320 px (< 60 s);
``--full`` adds ResNet-50 at 480 px.
"""

from __future__ import annotations

import statistics
import time

import torch

from inference.detection.builders import build_detector


def _time(model: torch.nn.Module, images: list[torch.Tensor]) -> float:
    start = time.perf_counter()
    with torch.inference_mode():
        model(images)
    return time.perf_counter() - start


def _pair(backbone: str, size: int, proposals: int, reps: int, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    base = build_detector(
        arch="baseline", backbone=backbone, num_classes=9, min_size=size,
        rpn_pre_nms_top_n_test=proposals, rpn_post_nms_top_n_test=proposals,
    ).eval()
    ctx = build_detector(
        arch="context", backbone=backbone, num_classes=9, min_size=size,
        rpn_pre_nms_top_n_test=proposals, rpn_post_nms_top_n_test=proposals,
    ).eval()
    # Same backbone + RPN + predictor weights; the RoI half of fc6 = baseline's fc6.
    state = base.state_dict()
    state = {k.replace("box_head.fc6.", "box_head.fc6_roi."): v for k, v in state.items()}
    ctx.load_state_dict(state, strict=False)
    # fc6's context half zeroed: the context path is still computed in full, but the class
    # scores equal the baseline's, so both arms post-process the same boxes (with random
    # weights the score distribution, hence the NMS work, would otherwise differ by chance).
    with torch.no_grad():
        ctx.roi_heads.box_head.fc6_ctx.weight.zero_()
    images = [torch.rand(3, size, size * 4 // 3)]
    with torch.inference_mode():
        same = torch.equal(base(images)[0]["boxes"], ctx(images)[0]["boxes"])
    for m in (base, ctx):
        _time(m, images)
    tb, tc = [], []
    for i in range(reps):  # ABBA order: neither arm always runs second (warm caches)
        if i % 2 == 0:
            tb.append(_time(base, images))
            tc.append(_time(ctx, images))
        else:
            tc.append(_time(ctx, images))
            tb.append(_time(base, images))
    # The context path alone (encoder on the coarse level + fc6's per-image context term),
    # timed in isolation: the part of the difference that is not scheduling noise.
    heads = ctx.roi_heads
    with torch.inference_mode():
        batch, _ = ctx.transform(images)
        feats = ctx.backbone(batch.tensors)
        parts = []
        for _ in range(reps):
            start = time.perf_counter()
            heads.box_head.context_term(heads.image_context(feats))
            parts.append(time.perf_counter() - start)
    mb, mc = statistics.median(tb), statistics.median(tc)
    # Ratio = median of the per-pair ratios: each pair runs back to back, so a load swing on
    # the shared CPU hits both arms of a pair and cancels out.
    paired = statistics.median(c / b for b, c in zip(tb, tc, strict=True))
    return {
        "backbone": backbone, "size": size, "proposals": proposals,
        "baseline_ips": 1.0 / mb, "context_ips": 1.0 / mc, "ratio": paired,
        "ratio_of_medians": mc / mb, "same_detections": same,
        "context_path_ms": statistics.median(parts) * 1000, "baseline_ms": mb * 1000,
    }


def _fast_fps(size: int, reps: int) -> float:
    torch.manual_seed(1)
    model = build_detector(
        arch="context", backbone="mobilenet_v3", num_classes=9, min_size=size, fast=True
    ).eval()
    images = [torch.rand(3, size, size * 4 // 3)]
    _time(model, images)
    return 1.0 / statistics.median(_time(model, images) for _ in range(reps))


def run(full: bool) -> dict:
    threads = torch.get_num_threads()
    # The ratio is measured on one thread: on a shared CPU, multi-threaded timings swing by
    # several x from one run to the next (OpenMP threads wait on each other).
    torch.set_num_threads(1)
    try:
        rows = [_pair("mobilenet_v3", 320, 150, reps=21 if not full else 41)]
        if full:
            rows.append(_pair("resnet50", 480, 1000, reps=7))
        fast_1 = _fast_fps(320, reps=10)
    finally:
        torch.set_num_threads(threads)
    fast = _fast_fps(320, reps=10)
    print(f"{'backbone':<14}{'px':>5}{'props':>7}{'base img/s':>12}{'ctx img/s':>11}{'ratio':>8}")
    for r in rows:
        print(
            f"{r['backbone']:<14}{r['size']:>5}{r['proposals']:>7}"
            f"{r['baseline_ips']:>12.2f}{r['context_ips']:>11.2f}{r['ratio']:>8.3f}"
        )
    for r in rows:
        print(f"{r['backbone']}: context path alone {r['context_path_ms']:.1f} ms of a"
              f" {r['baseline_ms']:.0f} ms baseline forward"
              f" ({100 * r['context_path_ms'] / r['baseline_ms']:.1f} %)")
    print(f"fast preset (context, mobilenet_v3, 320 px): {fast:.1f} frames/s on {threads}"
          f" threads, {fast_1:.1f} on 1 thread (goal >= 10)")
    result = {
        "baseline": "baseline faster r-cnn, same backbone/input/proposals",
        "ratio": rows[0]["ratio"],
        "goal_ratio": 1.05,
        "ratio_of_medians": rows[0]["ratio_of_medians"],
        "context_path_ms": rows[0]["context_path_ms"],
        "baseline_ms": rows[0]["baseline_ms"],
        "same_detections": rows[0]["same_detections"],
        "mobilenet_baseline_ips": rows[0]["baseline_ips"],
        "mobilenet_context_ips": rows[0]["context_ips"],
        "fast_fps": fast,
        "fast_fps_1thread": fast_1,
        "fast_threads": threads,
        "ratio_threads": 1,
    }
    if full:
        result.update(
            r50_ratio=rows[1]["ratio"],
            r50_context_path_ms=rows[1]["context_path_ms"],
            r50_baseline_ips=rows[1]["baseline_ips"],
            r50_context_ips=rows[1]["context_ips"],
        )
    return result
