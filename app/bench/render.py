"""Simulator rendering speed: 640x480 RGB + depth + instance ids per second.

Poses come from the dataset planner (robot views facing hazards, people in view), textures
and sensor noise on, people compiled per frame outside the timed loop (as the dataset does
once per frame). No ray-casting baseline: trimesh needs rtree/embree for rays, neither is
installed, and without them it takes tens of seconds per frame; the target is 60 frames/s.
The machine is shared (2 cores): frames/s per CPU second of this process is reported too,
with the load average, because wall-clock figures fall with whatever else runs.
Also reported: the full labelled frame (boxes, occlusion by rendering each visible object
alone, stixels) per second, which is what dataset generation pays.
"""

from __future__ import annotations

import os
import time


def run(full: bool = False) -> dict:
    import numpy as np

    from inference.camera import CameraMount
    from maps.sim import objects as ob
    from maps.sim.dataset import DatasetOptions, ViewPlanner
    from maps.sim.sim import Simulator
    from maps.sim.world import build_world

    n = 400 if full else 100
    world = build_world(0)
    sim = Simulator(world)
    planner = ViewPlanner(world)
    opts = DatasetOptions()
    rng = np.random.default_rng(0)
    views = []
    while len(views) < n:
        cls = ob.CLASSES[len(views) % len(ob.CLASSES)]
        targets = planner.by_class.get(cls) or planner.by_class["staircase"]
        pose = planner.pose_for(rng, targets[int(rng.integers(len(targets)))], opts)
        if pose is None:
            continue
        mount = CameraMount(float(rng.uniform(*opts.height)),
                            float(np.deg2rad(rng.uniform(*opts.pitch_deg))))
        people = world.people(float(rng.uniform(0, 600)))
        views.append((pose, mount, people, sim.dynamic_faces(people)))
    sim.renderer.render(views[0][0], views[0][1], dynamic=views[0][3])  # warm caches
    t = time.perf_counter()
    c = time.process_time()
    tris = []
    for k, (pose, mount, _, dyn) in enumerate(views):
        raw = sim.renderer.render(pose, mount, dynamic=dyn, frame_key=k)
        tris.append(int(sum(raw.faces.nverts[f] - 2 for f in raw.drawn)))
    render_s = time.perf_counter() - t
    render_cpu = time.process_time() - c
    m = min(n, 40)
    t = time.perf_counter()
    c = time.process_time()
    for k, (pose, mount, people, _) in enumerate(views[:m]):
        sim.frame(pose, mount, extra=people, frame_key=k)
    label_s = time.perf_counter() - t
    label_cpu = time.process_time() - c
    fps = n / render_s
    print(f"{'what':<46} {'frames':>6} {'seconds':>8} {'frames/s':>9}")
    print(f"{'render RGB+depth+ids 640x480 (textures, noise)':<46} {n:6d} {render_s:8.2f} "
          f"{fps:9.1f}")
    print(f"{'labelled frame (+boxes, occlusion, stixels)':<46} {m:6d} {label_s:8.2f} "
          f"{m / label_s:9.1f}")
    print(f"{'render, per CPU second of this process':<46} {n:6d} {render_cpu:8.2f} "
          f"{n / render_cpu:9.1f}")
    print(f"{'labelled, per CPU second of this process':<46} {m:6d} {label_cpu:8.2f} "
          f"{m / label_cpu:9.1f}")
    print(f"visible triangles per frame: mean {np.mean(tris):.0f}, max {max(tris)}")
    return {"fps": round(fps, 1), "target_fps": 60, "frames": n,
            "labelled_fps": round(m / label_s, 1),
            "fps_per_cpu_second": round(n / render_cpu, 1),
            "labelled_fps_per_cpu_second": round(m / label_cpu, 1),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "visible_triangles_mean": round(float(np.mean(tris)), 1),
            "visible_triangles_max": int(max(tris)),
            "baseline": None, "width": 640, "height": 480}
