"""`hazardnav bench live`: one robot frame through the whole live pipeline, on the default
detector's fast preset.

The Live map's loop, as `make demo` runs it: the simulator renders the camera, then detect
(context Faster R-CNN, EfficientNet-Lite0, pretrained backbone, fast preset, its default 416 px), distance,
stixels (a StixelNet), tracking, hazard map, planning with replanning (A* + DWA, the stixels'
points in the costmap), zones, and the scene update a browser receives (a real viser server
with one websocket client draining every message). The detector's head is untrained here (its
boxes are what a fresh model gives; the pipeline's score threshold is set to keep ten per
frame, so distance and tracking have work to do): its speed is what a trained one has.

Measured per frame (median over the frames after a warm-up): each stage's wall time, the
simulator's render (not part of a robot's pipeline: a real robot's camera gives the frame)
and the scene update. `ratio` = detector alone ms / whole pipeline ms (1.0 would mean the
rest costs nothing). Goal: >= 10 frames/s on 2 cores.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from app.bench.livemap import _drain_client  # one websocket client that drains every message

DETECTIONS = 10


def _detector(min_size: int | None = None) -> tuple[Any, list[str]]:
    import torch

    from inference.detection.builders import build_detector
    from inference.detection.data import to_tensor
    from inference.detection.fold import fold_frozen_batchnorm
    from maps.sim.objects import CLASSES

    names = list(CLASSES)
    model = build_detector(arch="context", num_classes=len(names) + 1, fast=True,
                           min_size=min_size, box_score_thresh=0.0,
                           box_detections_per_img=DETECTIONS).eval()
    fold_frozen_batchnorm(model)  # as the Live map's loader does (load_detector for_inference)

    def predict(rgb: np.ndarray) -> list[dict]:
        with torch.inference_mode():
            out = model([to_tensor(rgb)])[0]
        return [{"class_name": names[int(lab) - 1], "box": [float(v) for v in box],
                 "score": float(sc)}
                for box, lab, sc in zip(out["boxes"], out["labels"], out["scores"], strict=True)
                if 0 < int(lab) <= len(names)]

    return predict, names


def _stixels() -> Any:
    import torch

    from inference.stixels.model import StixelNet, predict_rows

    net = StixelNet().eval()

    def predict(frame: Any) -> list[int | None]:
        with torch.inference_mode():
            return predict_rows(net, frame.rgb)[0].as_store_rows()

    predict.stripe_width = net.config.stripe_width  # type: ignore[attr-defined]
    return predict


def _frames(min_size: int | None, warm: int, n: int) -> dict:
    import viser

    from app.live.sim_drive import SimDrive
    from app.live.view import live_view
    from app.pipeline import ModelDetections, Stixels
    from app.ui.live_scene import LiveScene

    predict, _ = _detector(min_size)
    stix = _stixels()
    row = {"id": 1, "name": "bench (untrained head)"}
    detect = ModelDetections(lambda: row, lambda _r: predict, score_threshold=0.0)
    drive = SimDrive(seed=0, detect_stage=detect,
                     stixel_stage=Stixels(lambda: row, lambda _r: stix))
    server = viser.ViserServer(host="127.0.0.1", port=8795, verbose=False)
    thread, stop, _received = _drain_client(server.get_port())
    deadline = time.monotonic() + 10
    while not server.get_clients() and time.monotonic() < deadline:
        time.sleep(0.05)
    scene = LiveScene(server.scene)
    scene.set_map(drive.grid)
    stages: dict[str, list[float]] = {}
    render, update, total, dets, detector_alone = [], [], [], [], []
    trail: list[tuple[float, float]] = []
    frame = None
    try:
        for k in range(warm + n):
            t0 = time.perf_counter()
            frame = drive.frame()
            t1 = time.perf_counter()
            res = drive.pipeline(frame)
            t2 = time.perf_counter()
            trail.append(drive.pose[:2])
            with server.atomic():
                scene.update(live_view(drive, trail[-200:], res))
            server.flush()
            t3 = time.perf_counter()
            from maps.dwa import RobotState, step

            s = step(RobotState(*drive.pose), *res.command, drive.dt)
            drive.pose, drive.t = (s.x, s.y, s.yaw), drive.t + drive.dt
            if k < warm:
                continue
            if res.errors:
                raise RuntimeError(f"pipeline stage failed: {res.errors}")
            for name, ms in res.timings_ms.items():
                stages.setdefault(name, []).append(ms)
            render.append((t1 - t0) * 1e3)
            update.append((t3 - t2) * 1e3)
            total.append((t3 - t1) * 1e3)
            dets.append(len(res.detections))
            # the detector alone on the same frame (the ratio's baseline)
            a = time.perf_counter()
            predict(frame.rgb)
            detector_alone.append((time.perf_counter() - a) * 1e3)
    finally:
        stop.set()
        thread.join(timeout=2)
        server.stop()

    med = {name: float(np.median(v)) for name, v in stages.items()}
    med["scene update"] = float(np.median(update))
    h, w = frame.rgb.shape[:2]
    return {"stage_ms": med, "frame_ms": float(np.median(total)),
            "detector_alone_ms": float(np.median(detector_alone)),
            "sim_render_ms": float(np.median(render)), "image": [w, h],
            "detections_per_frame": float(np.mean(dets))}


def run(full: bool = False) -> dict:
    import torch

    from inference.detection.builders import DEFAULT_MIN_SIZE

    torch.set_num_threads(2)
    warm, n = (5, 100) if full else (3, 20)
    default = DEFAULT_MIN_SIZE["efficientnet_lite0"]
    sizes = {f"{default} px (default)": None, "320 px (train with --min-size 320)": 320}
    runs = {label: _frames(size, warm, n) for label, size in sizes.items()}
    main = runs[next(iter(sizes))]
    whole, alone = main["frame_ms"], main["detector_alone_ms"]
    w, h = main["image"]
    print(f"live pipeline, {n} frames of {w}x{h} (simulated camera), context Faster R-CNN "
          f"efficientnet_lite0, fast preset, {torch.get_num_threads()} threads")
    labels = list(runs)
    print(f"{'stage (ms)':16s}" + "".join(f"{lab:>36s}" for lab in labels))
    for name in main["stage_ms"]:
        print(f"{name:16s}" + "".join(f"{r['stage_ms'][name]:30.1f} {r['stage_ms'][name] / r['frame_ms']:4.0%}"
                                      for r in runs.values()))
    print(f"{'whole frame':16s}" + "".join(f"{r['frame_ms']:30.1f} {1000 / r['frame_ms']:4.1f}/s"
                                          for r in runs.values()))
    print(f"{'detector alone':16s}" + "".join(
        f"{r['detector_alone_ms']:30.1f} {1000 / r['detector_alone_ms']:4.1f}/s"
        for r in runs.values()))
    print(f"(the simulator's render, not part of a robot's loop: {main['sim_render_ms']:.1f} ms)")
    small = runs[labels[1]]
    return {
        "frames": n, "image": [w, h], "detections_per_frame": main["detections_per_frame"],
        "stage_ms": {k: round(v, 2) for k, v in main["stage_ms"].items()},
        "frame_ms": round(whole, 2), "frames_per_s": round(1000 / whole, 2),
        "baseline": "detector alone (same frames, same model)",
        "detector_alone_ms": round(alone, 2), "ratio": round(alone / whole, 3),
        "frames_per_s_320px": round(1000 / small["frame_ms"], 2),
        "sim_render_ms": round(main["sim_render_ms"], 2),
        "meets_10_fps": bool(1000 / whole >= 10),
    }
