"""The tracking reference experiment: hazards and walking people tracked along a simulated
robot run, scored against the simulator's own positions.

No click here: `app/cli/experiments_geometry.py` is the command and prints what this returns.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from labeling.errors import HazardnavError

if TYPE_CHECKING:
    from maps.sim.world import World


class ExperimentError(HazardnavError):
    """The experiment cannot run as asked (say, no robot route in that world)."""


def footprint_distance(p: np.ndarray, polygons) -> float:
    """Distance (m) from map point p to the nearest footprint polygon; 0 inside one."""
    best = np.inf
    for poly in polygons:
        q = np.asarray(poly, float)
        nxt = np.roll(q, -1, axis=0)
        cross = (q[:, 1] > p[1]) != (nxt[:, 1] > p[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            xs = q[:, 0] + (p[1] - q[:, 1]) * (nxt[:, 0] - q[:, 0]) / (nxt[:, 1] - q[:, 1])
        if np.count_nonzero(cross & (p[0] < xs)) % 2:
            return 0.0
        ab = nxt - q
        t = np.clip(np.einsum("ij,ij->i", p - q, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
        best = min(best, float(np.min(np.hypot(*(q + t[:, None] * ab - p).T))))
    return best


def run_tracking(frames: int, seed: int, fps: float,
                 progress: Callable[[float, str], None] | None = None, world: World | None = None) -> dict:
    """People and hazards tracked along a simulated robot run, scored against the simulator.

    Detections are the frames' true boxes (so this measures geometry + tracking, not the
    detector); positions come from estimate_distances on the run's depth, with each
    detection's range given to the tracker (far detections are noisier). Scored, per person:
    identity switches (a person's detection joining a different track than its previous one,
    re-acquisition under a new id included), tracks per person, and the confirmed track's
    position error against the walker's true centre on frames where the person is detected
    and while it is coasting unseen (1-10 frames); per static object: tracks per object and
    the confirmed track's distance from the object's footprint.

    World 3 is the default because its scripted route meets the walkers: in worlds 0-2 the
    route sees almost no one (a run where nobody walks by says nothing about people).
    `world` replaces the generated world `seed` (an edited or hand-built one); the route is
    still scripted with `seed`. Raises ExperimentError when the simulator cannot script a
    route in the world.
    """
    from inference.depth import to_metres
    from inference.distance import estimate_distances
    from inference.tracking import Tracker, TrackerSettings
    from maps.sim.run import RobotRun, scripted_route
    from maps.sim.world import build_world

    if not fps > 0:
        raise ExperimentError(f"--fps must be > 0, got {fps}")
    if frames < 1:
        raise ExperimentError(f"--frames must be >= 1, got {frames}")
    if world is None:
        world = build_world(seed)
    route = scripted_route(world, seed)
    if len(route) < 2:  # the simulator found no collision-free leg in this world
        raise ExperimentError(f"world {world.seed}: no robot route (the walk found no free leg); "
                              "try another --seed")
    run = RobotRun(world, route, fps=fps, max_frames=frames, loop=True)
    walkers = {w.id for w in world.walkers}
    footprints = {o.id: o.footprints for o in world.objects if o.footprints}
    tracker = Tracker(TrackerSettings(dt_s=1.0 / fps))
    last_track: dict[int, int] = {}
    tracks_of: dict[int, set] = {}
    switches = person_dets = 0
    person_err: list[float] = []
    coast_err: list[float] = []
    static_err: list[float] = []
    n_det = n_frames = 0
    for k, f in enumerate(run):
        n_frames += 1
        objs = [o for o in f.objects if o.visible_px >= 40]
        if objs:
            boxes = np.array([o.box for o in objs], float)
            boxes[:, 2:] += 1
            res = estimate_distances(boxes, [o.cls for o in objs], to_metres(f.depth), f.intrinsics, f.mount)
            ok = res.method != "none"
            pts = res.points_map(f.pose)[ok, :2]
            rng = res.distance_m[ok]
            kept = [o for o, g in zip(objs, ok, strict=True) if g]
        else:
            pts, rng, kept = np.zeros((0, 2)), np.zeros(0), []
        step = tracker.step(pts, [o.cls for o in kept], rng)
        n_det += len(kept)
        truth = {int(p["id"]): (p["x"], p["y"]) for p in f.people}
        conf = {t.id: t for t in tracker.tracks()}
        for o, tid in zip(kept, step.det_track_ids, strict=True):
            tid = int(tid)
            tracks_of.setdefault(o.id, set()).add(tid)
            person = o.id in walkers
            if person and o.id in last_track and last_track[o.id] != tid:
                switches += 1
            last_track[o.id] = tid
            if tid not in conf:
                continue
            t = conf[tid]
            if person and o.id in truth:
                person_dets += 1
                person_err.append(float(np.hypot(t.x - truth[o.id][0], t.y - truth[o.id][1])))
            elif not person and o.id in footprints:
                static_err.append(footprint_distance(np.array([t.x, t.y]), footprints[o.id]))
        seen = {o.id for o in kept}
        for pid, tid in last_track.items():
            if pid in walkers and pid not in seen and pid in truth and tid in conf and 1 <= conf[tid].unseen <= 10:
                coast_err.append(float(np.hypot(conf[tid].x - truth[pid][0], conf[tid].y - truth[pid][1])))
        if progress is not None:
            progress((k + 1) / frames, f"{len(tracker)} tracks")
    people_seen = [i for i in tracks_of if i in walkers]
    static_seen = [i for i in tracks_of if i not in walkers]
    per_obj = [len(tracks_of[i]) for i in static_seen]

    def q(a: list[float], p: float) -> float | None:
        return float(np.percentile(a, p)) if a else None

    out = {
        "world": seed, "frames": n_frames, "detections": n_det, "people_seen": len(people_seen),
        "person_detections": person_dets, "person_id_switches": switches,
        "person_tracks_per_person": float(np.mean([len(tracks_of[i]) for i in people_seen])) if people_seen else None,
        "static_objects_seen": len(static_seen),
        "static_tracks_per_object": float(np.mean(per_obj)) if per_obj else None,
        "static_objects_one_track": float(np.mean([n == 1 for n in per_obj])) if per_obj else None,
        "person_position_err_median_m": q(person_err, 50), "person_position_err_p90_m": q(person_err, 90),
        "person_coasting_err_median_m": q(coast_err, 50),
        "static_footprint_dist_median_m": q(static_err, 50), "static_footprint_dist_p90_m": q(static_err, 90),
    }
    return out
