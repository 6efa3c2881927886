"""Labelled datasets from the simulator: views a robot would have, written into the store.

Views are planned so every class shows up at every occlusion level: frame i picks a target
class (cycling through all eight) and a wanted occlusion level (drawn from `occlusion_mix`),
stands the robot on a free cell 2-7 m from a target of that class with a clear line of
sight in the occupancy grid, faces it (with jitter), and for medium/high levels places people
or furniture between camera and target, re-trying placements until the measured occlusion
level matches (or the tries run out: the labels are exact either way, only the balance
suffers). Background people walk their loops at a random time. Several worlds (seeds
derived from the dataset seed) are used for variety. Every box stored carries its object's
true visible mask (maps/sim/labels.py) as an RLE.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from inference.camera import CameraMount, Pose2D
from labeling.masks import from_bitmap
from maps.sim import objects as ob
from maps.sim.labels import STRIPE
from maps.sim.sim import SimFrame, Simulator
from maps.sim.world import World, build_world

LEVELS = ("low", "medium", "high")
DYNAMIC_ID0 = 8000


@dataclass(frozen=True)
class DatasetOptions:
    """Knobs of the generator; distances in metres, angles in degrees."""

    occlusion_mix: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    distance: tuple[float, float] = (2.0, 7.0)
    height: tuple[float, float] = (0.5, 0.7)
    pitch_deg: tuple[float, float] = (6.0, 16.0)
    min_visible_px: int = 40  # smaller objects are drawn but get no box
    frames_per_world: int = 100
    max_worlds: int = 5
    tries: int = 4  # renders per frame to hit the wanted occlusion level

    def __post_init__(self) -> None:
        for name in ("occlusion_mix", "split_fractions"):
            v = getattr(self, name)
            if len(v) != 3 or min(v) < 0 or sum(v) <= 0:
                raise ValueError(f"{name} needs three non-negative weights, got {v}")


class ViewPlanner:
    """Picks robot poses and occluders in one world."""

    def __init__(self, world: World) -> None:
        self.world = world
        free = world.free_mask()
        rr, cc = np.nonzero(free)
        self.free_xy = np.column_stack(world.grid.cell_to_world(rr, cc))
        self.grid_free = world.grid.data == 0
        self.by_class: dict[str, list[ob.SceneObject]] = {}
        for o in world.objects:
            if o.cls in ob.CLASSES:
                self.by_class.setdefault(o.cls, []).append(o)
        person_free = world.free_mask(0.3)
        rr, cc = np.nonzero(person_free)
        self.person_xy = np.column_stack(world.grid.cell_to_world(rr, cc))

    def _line_clear(self, a: np.ndarray, b: np.ndarray, stop: float) -> bool:
        d = np.linalg.norm(b - a)
        if d <= stop:
            return True
        n = int((d - stop) / 0.05) + 2
        pts = a[None] + np.linspace(0, (d - stop) / d, n)[:, None] * (b - a)[None]
        r, c = self.world.grid.world_to_cell(pts[:, 0], pts[:, 1])
        ok = self.world.grid.inside(r, c)
        return bool(ok.all() and self.grid_free[r, c].all())

    def target_point(self, o: ob.SceneObject) -> np.ndarray:
        if o.footprints:
            pts = np.concatenate(o.footprints)
            return pts.mean(0)
        return np.array(o.pose[:2])

    def pose_for(self, rng: np.random.Generator, target: ob.SceneObject,
                 opts: DatasetOptions) -> Pose2D | None:
        c = self.target_point(target)
        d = np.linalg.norm(self.free_xy - c, axis=1)
        want = rng.uniform(*opts.distance)
        cand = np.nonzero(np.abs(d - want) < 0.5)[0]
        if target.cls in ("elevator", "glass_door"):
            n = np.array([np.cos(target.pose[2]), np.sin(target.pose[2])])
            dots = (self.free_xy[cand] - c) @ n / np.maximum(d[cand], 1e-6)
            cand = cand[dots > 0.4] if target.cls == "elevator" else cand[np.abs(dots) > 0.4]
        if not len(cand):
            cand = np.argsort(np.abs(d - want))[:200]
        stop = 0.5 * max(target.extents[0], target.extents[1]) + 0.3
        for j in rng.permutation(cand)[:40]:
            p = self.free_xy[j]
            if self._line_clear(p, c, stop):
                yaw = float(np.arctan2(c[1] - p[1], c[0] - p[0]) + rng.normal(0, 0.12))
                return Pose2D(float(p[0]), float(p[1]), yaw)
        return None

    def occluders(self, rng: np.random.Generator, pose: Pose2D, target: np.ndarray,
                  half_width: float, lateral: float, n: int, first_id: int
                  ) -> list[ob.SceneObject]:
        """`n` people or furniture on free cells between camera and target. `lateral` is
        the offset from the line of sight in units of (target half width + 0.25 m): 0 hides
        the middle of the target, ~1 only its side."""
        cam = np.array([pose.x, pose.y])
        v = target - cam
        dist = float(np.linalg.norm(v))
        if dist < 2.0 or n <= 0:
            return []
        u = v / dist
        perp = np.array([-u[1], u[0]])
        side = float(rng.choice([-1.0, 1.0]))
        out: list[ob.SceneObject] = []
        for k in range(n):
            along = max(1.3, rng.uniform(0.3, 0.6) * dist)
            # the occluder's offset at its own distance, scaled to the target's angular size
            spread = (half_width + 0.25) * along / dist
            lat = side * lateral * spread + (k - (n - 1) / 2) * 0.45
            p = cam + along * u + lat * perp
            r, c = self.world.grid.world_to_cell(p[0], p[1])
            if not (self.world.grid.inside(r, c) and self.grid_free[r, c]):
                continue
            heading = float(rng.uniform(-np.pi, np.pi))
            if rng.random() < 0.7:
                look = ob.PersonLook.random(rng)
                out.append(ob.person(look, first_id + k, float(p[0]), float(p[1]), heading,
                                     float(rng.uniform(0, 2 * np.pi))))
            else:
                kind = str(rng.choice(["shelf", "sofa", "planter", "desk"]))
                out.append(ob.furniture(rng, first_id + k, float(p[0]), float(p[1]),
                                        float(np.arctan2(perp[1], perp[0])), kind=kind))
        return out

    def person_target(self, rng: np.random.Generator, first_id: int) -> ob.SceneObject:
        p = self.person_xy[int(rng.integers(len(self.person_xy)))]
        return ob.person(ob.PersonLook.random(rng), first_id, float(p[0]), float(p[1]),
                         float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0, 2 * np.pi)))


def plan_frame(sim: Simulator, planner: ViewPlanner, rng: np.random.Generator, cls: str,
               level: str, opts: DatasetOptions, frame_key: int) -> tuple[SimFrame, dict]:
    """Render one planned view; returns the frame and what was planned (for meta)."""
    world = sim.world
    t = float(rng.uniform(0, 600))
    people = world.people(t)
    extra_target: list[ob.SceneObject] = []
    if cls == "person" or not planner.by_class.get(cls):
        target = planner.person_target(rng, DYNAMIC_ID0)
        extra_target = [target]
        cls = "person"
    else:
        target = planner.by_class[cls][int(rng.integers(len(planner.by_class[cls])))]
    pose = None
    for _ in range(5):
        pose = planner.pose_for(rng, target, opts)
        if pose is not None:
            break
        if cls == "person":
            target = planner.person_target(rng, DYNAMIC_ID0)
            extra_target = [target]
    if pose is None:
        p = planner.free_xy[int(rng.integers(len(planner.free_xy)))]
        pose = Pose2D(float(p[0]), float(p[1]), float(rng.uniform(-np.pi, np.pi)))
    mount = CameraMount(float(rng.uniform(*opts.height)),
                        float(np.deg2rad(rng.uniform(*opts.pitch_deg))))
    # background people must not stand on the camera or the target
    cam = np.array([pose.x, pose.y])
    tp = planner.target_point(target)
    people = [p for p in people if np.hypot(p.pose[0] - cam[0], p.pose[1] - cam[1]) > 0.8
              and (cls != "person" or np.hypot(p.pose[0] - tp[0], p.pose[1] - tp[1]) > 0.6)]
    best = None
    half = 0.5 * max(target.extents[0], target.extents[1])
    # occluder placement adapts between tries: sideways when too occluded, inwards (and one
    # more occluder for 'high') when not occluded enough
    lateral = {"low": 0.0, "medium": 0.9, "high": 0.0}[level]
    n_occ = {"low": 0, "medium": 1, "high": 1 + int(half > 1.0)}[level]
    step = 0.5
    rank = {None: -1, "low": 0, "medium": 1, "high": 2}
    for attempt in range(max(1, opts.tries)):
        occ = planner.occluders(rng, pose, tp, half, lateral, n_occ, DYNAMIC_ID0 + 10)
        frame = sim.frame(pose, mount, extra=people + extra_target + occ, time=t,
                          frame_key=frame_key * 16 + attempt)
        lab = next((o for o in frame.objects if o.id == target.id), None)
        got = lab.level if lab is not None else None
        score = (got == level, lab is not None)
        if best is None or score > best[0]:
            best = (score, frame, got)
        if got == level or lab is None:
            if lab is None and level != "low":
                n_occ, lateral = max(1, n_occ - 1), lateral + step  # hid it completely
                continue
            break
        if rank[got] > rank[level]:
            lateral += step
        else:
            lateral = max(0.0, lateral - step)
            if level == "high" and attempt >= 1:
                n_occ += 1
        step *= 0.7
    _, frame, got = best
    plan = {"target_id": int(target.id), "target_class": cls, "wanted_level": level,
            "got_level": got, "time": t}
    return frame, plan


def _pick(rng: np.random.Generator, names: tuple[str, ...], weights) -> str:
    w = np.asarray(weights, float)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


SPLIT_NAMES = ("train", "val", "test")


def dataset_frame(sim: Simulator, planner: ViewPlanner, seed: int, index: int, target_class: str,
                  opts: DatasetOptions) -> tuple[SimFrame, dict, str]:
    """Frame `index` of the dataset with `seed`: (frame, plan, split). The generator and
    anyone reproducing one of its frames exactly (the distance experiment re-renders frames
    for their noise-free ground truth) call this one function, so the random draws cannot
    drift apart."""
    rng = np.random.default_rng([seed, index])
    level = _pick(rng, LEVELS, opts.occlusion_mix)
    split = _pick(rng, SPLIT_NAMES, opts.split_fractions)
    frame, plan = plan_frame(sim, planner, rng, target_class, level, opts, index)
    return frame, plan, split


def write_frame(store, frame: SimFrame, *, split: str, name: str, meta: dict,
                min_visible_px: int = 40) -> tuple[int, int]:
    """One frame (image, depth, boxes with their visible masks, stixels) in one transaction;
    returns (image id, boxes)."""
    n_boxes = 0
    with store.atomic():
        image_id = store.images.add(
            frame.rgb, split=split, source="synthetic", name=name, depth=frame.depth,
            depth_scale=1000.0, intrinsics=frame.intrinsics.to_dict(),
            pose=(frame.pose.x, frame.pose.y, frame.pose.yaw), meta=meta)
        if store.boxes.of_image(image_id):  # identical bytes already stored: leave it alone
            return image_id, 0
        for o in frame.objects:
            x1, y1, x2, y2 = o.box
            if o.visible_px < min_visible_px or x2 - x1 < 3 or y2 - y1 < 3:
                continue
            mask = from_bitmap(o.visible_mask(frame.instances, frame.surface_ids))
            store.boxes.add(image_id, o.cls, x1, y1, x2, y2, source="human", occlusion=o.level,
                            occlusion_fraction=float(o.occlusion), review="accepted", mask=mask)
            n_boxes += 1
        store.stixels.replace(image_id, frame.stixels, stripe_width=STRIPE, source="human")
    return image_id, n_boxes


def generate_dataset(store, n_images: int, seed: int, *,
                     progress: Callable[[float, str], None] | None = None,
                     options: DatasetOptions | None = None) -> dict:
    """Write `n_images` labelled frames into `store`; deterministic for (n_images, seed,
    options). Returns counts (boxes per class and occlusion level) and timing."""
    opts = options or DatasetOptions()
    if n_images < 1:
        raise ValueError(f"n_images must be >= 1, got {n_images}")
    t0 = time.perf_counter()
    n_worlds = int(min(opts.max_worlds, max(1, -(-n_images // opts.frames_per_world))))
    sims: list[Simulator] = []
    planners: list[ViewPlanner] = []
    for k in range(n_worlds):
        w = build_world(seed * 7919 + k)
        sims.append(Simulator(w))
        planners.append(ViewPlanner(w))
    counts: dict[str, dict[str, int]] = {c: dict.fromkeys(LEVELS, 0) for c in ob.CLASSES}
    n_boxes = 0
    ids = []
    for i in range(n_images):
        k = i % n_worlds
        cls = ob.CLASSES[(i // n_worlds) % len(ob.CLASSES)]
        frame, plan, split = dataset_frame(sims[k], planners[k], seed, i, cls, opts)
        meta = {"generator": "hazardnav.sim", "seed": seed, "index": i,
                "world_seed": sims[k].world.seed,
                "mount": frame.mount.to_dict(),
                "plan": plan,
                "objects": [o.to_json() for o in frame.objects],
                "people": [{"x": p.get("x"), "y": p.get("y")} for p in frame.people]}
        image_id, nb = write_frame(store, frame, split=split, name=f"sim_{seed}_{i:05d}.png",
                                   meta=meta, min_visible_px=opts.min_visible_px)
        ids.append(image_id)
        n_boxes += nb
        for o in frame.objects:
            if o.visible_px >= opts.min_visible_px:
                counts[o.cls][o.level] += 1
        if progress is not None:
            progress((i + 1) / n_images, f"frame {i + 1}/{n_images}")
    return {"images": n_images, "image_ids": [ids[0], ids[-1]], "boxes": n_boxes,
            "worlds": [s.world.seed for s in sims], "per_class_level": counts,
            "seconds": round(time.perf_counter() - t0, 2)}

