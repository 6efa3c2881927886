"""`hazardnav experiment distance|tracking`: the geometry reference experiments. Each
rebuilds the simulator's worlds for its frames, so the ground truth is the simulated scene
itself, and prints a table plus one JSON line of figures.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

import click

from app.cli.main import CliContext, pass_ctx
from app.cli.progress import fraction_bar
from app.cli.shared import EXPERIMENT_HELP, ensure_synthetic, shared_group

if TYPE_CHECKING:
    import numpy as np


def register(cli: click.Group) -> None:
    experiment = shared_group(cli, "experiment", EXPERIMENT_HELP)

    @experiment.command("tracking")
    @click.option("--frames", type=int, default=300, show_default=True, help="Frames of the robot run.")
    @click.option("--seed", type=int, default=3, show_default=True,
                  help="World and route seed of the simulated run (3: the route meets the walkers).")
    @click.option("--fps", type=float, default=10.0, show_default=True,
                  help="Camera frames per second (sets the tracker's time step).")
    def experiment_tracking(frames: int, seed: int, fps: float) -> None:
        """Reference: track hazards and walking people over a simulated robot run (true
        boxes -> distance -> map points -> tracker); identity switches and position error."""
        tracking_experiment(frames, seed, fps)

    @experiment.command("distance")
    @click.option("--images", type=int, default=200, show_default=True, help="Synthetic frames to generate.")
    @click.option("--seed", type=int, default=0, show_default=True,
                  help="Seed for the synthetic frames.")
    @click.option("--statistic", type=click.Choice(["contact", "percentile", "median", "layer"]), default="contact",
                  show_default=True,
                  help="Robust statistic of the valid depth in a box's inner region.")
    @click.option("--percentile", type=float, default=20.0, show_default=True,
                  help="Which depth percentile, with --statistic percentile.")
    @pass_ctx
    def experiment_distance(ctx: CliContext, images: int, seed: int, statistic: str, percentile: float) -> None:
        """Reference: distance/3D position of ground-truth boxes vs the simulator's objects."""
        distance_experiment(ctx, images, seed, {"statistic": statistic, "percentile": percentile})


def _rerender(meta: dict, cache: dict):
    """See app.experiments.distance.rerender_frame (kept under this name for callers)."""
    from app.experiments.distance import rerender_frame

    return rerender_frame(meta, cache)


def _nearest_visible_point(frame, obj_id: int, footprints, pose, rfac: np.ndarray):
    """See app.experiments.distance.nearest_visible_point (kept under this name for callers)."""
    from app.experiments.distance import nearest_visible_point

    return nearest_visible_point(frame, obj_id, footprints, pose, rfac)


def distance_experiment(ctx: CliContext, images: int, seed: int, settings: dict | None = None) -> dict:
    """Distance and 3D position of every ground-truth box vs the simulated scene (the logic is
    app.experiments.distance; this generates or reuses the frames, shows progress and prints
    the table and the JSON line)."""
    from app.experiments.distance import collect_records, summarise
    from app.jobs.kinds.perception import distance_settings_from

    dset = distance_settings_from(settings or {})
    store = ctx.open_store()
    try:
        ensure_synthetic(store, images, seed)
        n = len(store.image_ids(source="synthetic"))
        with fraction_bar(f"re-rendering {n} frames for ground truth") as (progress, _log):
            recs, n_images, skipped, mismatched = collect_records(store, dset, progress)
    finally:
        store.close()
    figures, groups, worst = summarise(recs, skipped, mismatched, settings or {})
    _print_distance_table(figures, groups, worst, n_images)
    click.echo(json.dumps(figures))
    return figures


def _print_distance_table(figures: dict, groups: dict[str, dict], worst: list[dict], n_images: int) -> None:
    """The readable part of the report: one row per group, the headline, the worst boxes."""
    nan = float("nan")

    def f(x: float | None) -> float:
        return nan if x is None else x

    click.echo(f"distance experiment: true boxes of {n_images} synthetic frames vs the re-rendered scene "
               f"(nearest visible point of each object); {figures['skipped']} objects with nothing measurable, "
               f"{figures['not_reproducible']} frames not reproducible, skipped")
    click.echo(f"{'group':18s} {'n':>5s} {'no dist':>7s} {'floor':>6s} {'mean err m':>10s} "
               f"{'median |err|':>12s} {'p95 |err|':>9s} {'pos MSE m2':>10s}")
    for k, st in groups.items():
        click.echo(f"{k:18s} {st['n']:5d} {st['no_distance']:7d} {st['floor_plane']:6d} "
                   f"{f(st['mean_err_m']):10.3f} {f(st['median_abs_err_m']):12.3f} "
                   f"{f(st['p95_abs_err_m']):9.3f} {f(st['position_mse_m2']):10.4f}")
    overall, trimmed = figures["position_mse_m2"], figures["position_mse_without_worst5pct_m2"]
    n_got = figures["boxes"] - figures["no_distance"]
    click.echo(f"overall 3D (floor-plane) position MSE, all {n_got} boxes with a distance: "
               f"{overall if overall is None else round(overall, 4)} m^2, "
               f"{figures['no_distance']} boxes without one (goal <= 0.02; seed 002: 0.084 with stereo)")
    click.echo(f"  without the worst 5% ({len(worst)} boxes): {trimmed if trimmed is None else round(trimmed, 4)} m^2; "
               f"median position sq. error {f(figures['median_position_sq_m2']):.4f} m^2")
    for why, c in figures["no_distance_reasons"].items():
        click.echo(f"  no distance, {c['n']:3d} boxes ({c['within_reach']} truly within reach): {why}")
    if figures["median_abs_err_m"] is not None:
        click.echo(f"median |distance error| {figures['median_abs_err_m']:.3f} m; "
                   f"within 0.25 m: {100 * figures['within_25cm']:.1f}%")
    click.echo("worst boxes (image, class, occlusion, method, true m, estimated m, sq. error m^2):")
    for r in worst[:10]:
        click.echo(f"  {r['image']:5d} {r['class']:16s} {r['level']:6s} {r['method']:11s} "
                   f"{r['true_m']:6.2f} {r['est_m']:6.2f} {r['sq_m2']:8.3f}")
    click.echo("worst boxes within the depth reach (true range < 10 m):")
    for r in figures["worst_within_reach"]:
        click.echo(f"  {r['image']:5d} {r['class']:16s} {r['level']:6s} {r['method']:11s} "
                   f"{r['true_m']:6.2f} {r['est_m']:6.2f} {r['sq_m2']:8.3f}")


def _footprint_distance(p: np.ndarray, polygons) -> float:
    """Distance (m) from map point p to the nearest footprint polygon; 0 inside one."""
    import numpy as np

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


def tracking_experiment(frames: int, seed: int, fps: float) -> dict:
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
    """
    import numpy as np

    from inference.depth import to_metres
    from inference.distance import estimate_distances
    from inference.tracking import Tracker, TrackerSettings
    from maps.sim.run import RobotRun, scripted_route
    from maps.sim.world import build_world

    world = build_world(seed)
    try:
        run = RobotRun(world, scripted_route(world, seed), fps=fps, max_frames=frames, loop=True)
    except ValueError as e:  # the simulator could not script a route in this world
        raise click.ClickException(f"world {seed}: no robot run ({e}); try another --seed") from None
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
    with fraction_bar(f"robot run, {frames} frames") as (progress, _log):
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
                    static_err.append(_footprint_distance(np.array([t.x, t.y]), footprints[o.id]))
            seen = {o.id for o in kept}
            for pid, tid in last_track.items():
                if pid in walkers and pid not in seen and pid in truth and tid in conf and 1 <= conf[tid].unseen <= 10:
                    coast_err.append(float(np.hypot(conf[tid].x - truth[pid][0], conf[tid].y - truth[pid][1])))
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
    click.echo(f"tracking experiment: world {seed}, {n_frames} frames at {fps} fps, {n_det} detections (true boxes)")
    for key, v in out.items():
        click.echo(f"  {key:32s} {v if not isinstance(v, float) else round(v, 3)}")
    click.echo(json.dumps(out))
    return out
