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
    """Re-render a stored synthetic frame from its generator record (world seed, dataset
    seed, index, planned target): the generator is deterministic, so this reproduces the
    frame, with the renderer's exact depth and per-pixel object ids. None when the render's
    labels differ from the stored ones (other generator options), so a ground truth is never
    taken from a different scene."""
    import numpy as np

    from maps.sim.dataset import LEVELS, DatasetOptions, ViewPlanner, _pick, plan_frame
    from maps.sim.sim import Simulator
    from maps.sim.world import build_world

    try:
        ws, seed, i = int(meta["world_seed"]), int(meta["seed"]), int(meta["index"])
        target_class = str(meta["plan"]["target_class"])
    except (KeyError, TypeError, ValueError):
        return None
    if ws not in cache:
        w = build_world(ws)
        cache[ws] = (Simulator(w), ViewPlanner(w))
    sim, planner = cache[ws]
    opts = DatasetOptions()
    rng = np.random.default_rng([seed, i])
    level = _pick(rng, LEVELS, opts.occlusion_mix)  # the generator's draws, in its order
    _pick(rng, ("train", "val", "test"), opts.split_fractions)
    frame, _plan = plan_frame(sim, planner, rng, target_class, level, opts, i)
    if [o.to_json() for o in frame.objects] != meta.get("objects"):
        return None
    return frame


def _nearest_visible_point(frame, obj_id: int, footprints, pose, rfac: np.ndarray):
    """Ground truth for one boxed object: the point of the object the camera sees (its
    pixels in the renderer's surface-id image, at the exact noiseless depth) nearest the
    camera in horizontal range, as map (x, y), and that range. For a transparent object the
    pane returns no depth, so its visible floor line (footprint boundary points whose pixel
    shows the pane) is a candidate too. None when nothing of it is measurable."""
    import numpy as np

    from inference.camera import backproject, project

    intr, mount = frame.intrinsics, frame.mount
    cands = []
    v, u = np.nonzero(frame.surface_ids == obj_id)
    if len(v):
        z = frame.depth_m[v, u]
        r = z * rfac[v, u]
        k = int(np.argmin(r))
        p = mount.optical_to_base(backproject(intr, np.array([u[k]]), np.array([v[k]]), np.array([z[k]])))
        cands.append((float(r[k]), pose.base_to_map(p)[0, :2]))
    pane = (frame.instances == obj_id) & (frame.surface_ids != obj_id)
    if pane.any() and footprints:
        pts = []
        for poly in footprints:
            q = np.asarray(poly, float)
            for a, b in zip(q, np.roll(q, -1, axis=0), strict=True):
                t = np.linspace(0, 1, max(2, int(np.ceil(np.hypot(*(b - a)) / 0.02))), endpoint=False)[:, None]
                pts.append(a + (b - a) * t)
        xy = np.concatenate(pts)
        base = pose.map_to_base(np.column_stack([xy, np.zeros(len(xy))]))
        pu, pv, pz = project(intr, mount.base_to_optical(base))
        ok = (pz > 0.05) & (pu >= 0) & (pu < intr.width - 0.5) & (pv >= 0) & (pv < intr.height - 0.5)
        iu, iv = np.round(pu[ok]).astype(int), np.round(pv[ok]).astype(int)
        # visible: the pane owns that pixel or its neighbour above (the line is its lower edge)
        seen = pane[iv, iu] | pane[np.maximum(iv - 1, 0), iu]
        if seen.any():
            cam = mount.translation()
            d = np.hypot(base[ok, 0] - cam[0], base[ok, 1] - cam[1])[seen]
            k = int(np.argmin(d))
            cands.append((float(d[k]), xy[ok][seen][k]))
    if not cands:
        return None
    r, xy = min(cands, key=lambda c: c[0])
    return np.asarray(xy, float), r


def _bin_of(d: float) -> str:
    """True-range bin; 10 m is the simulated depth camera's reach (no returns beyond)."""
    for lo, hi in ((0, 2), (2, 4), (4, 6), (6, 10)):
        if d < hi:
            return f"range {lo}-{hi} m"
    return "range 10+ m"


def distance_experiment(ctx: CliContext, images: int, seed: int, settings: dict | None = None) -> dict:
    """Distance and 3D position of every ground-truth box vs the simulated scene.

    Ground truth per object: its nearest visible point (see `_nearest_visible_point`), from
    the frame re-rendered exactly (`_rerender`): the quantity a depth camera can measure and
    a safety distance is about. (The footprint-only truth used before counted footprint
    points hidden behind occluders or inside the object, and had none for the people and
    occluders the generator places, a third of the boxes.) Estimated: estimate_distances on
    the stored noisy depth and the true box, in the map frame. Reported per class, occlusion
    level, method and true range; the headline is the plain MSE over all boxes, the worst
    cases are listed, a trimmed MSE is given only beside it.
    """
    import numpy as np

    from app.jobs.kinds.perception import _pose_for, camera_mount_for, distance_settings_from
    from inference.depth import to_metres
    from inference.distance import estimate_distances, range_factor
    from inference.intrinsics_io import from_store

    dset = distance_settings_from(settings or {})
    store = ctx.open_store()
    cache: dict[int, tuple] = {}
    recs: list[dict] = []
    skipped = mismatched = 0
    try:
        ensure_synthetic(store, images, seed)
        ids = store.image_ids(source="synthetic")
        with fraction_bar(f"re-rendering {len(ids)} frames for ground truth") as (progress, _log):
            for n_done, iid in enumerate(ids):
                progress((n_done + 1) / len(ids), f"image {iid}")
                img = store.image(iid)
                meta = img.get("meta") or {}
                objs = [o for o in meta.get("objects", []) if o.get("visible_px", 0) >= 40]
                if not objs or meta.get("world_seed") is None:
                    continue
                frame = _rerender(meta, cache)
                if frame is None:
                    mismatched += 1
                    continue
                world = cache[int(meta["world_seed"])][0].world
                intr = from_store(img["intrinsics"])
                mount = camera_mount_for(img)
                pose = _pose_for(img)
                depth = to_metres(store.load_depth(iid), scale=float(img["depth_scale"] or 1000.0))
                boxes = np.array([o["box"] for o in objs], float)
                boxes[:, 2:] += 1  # the sim's boxes are inclusive pixel bounds
                res = estimate_distances(boxes, [o["class"] for o in objs], depth, intr, mount, dset)
                est_xy = pose.base_to_map(res.point_base)[:, :2]
                rfac = range_factor(intr, mount)
                for j, o in enumerate(objs):
                    try:
                        fps = world.object(int(o["id"])).footprints
                    except KeyError:
                        fps = []
                    gt = _nearest_visible_point(frame, int(o["id"]), fps, pose, rfac)
                    if gt is None:
                        skipped += 1
                        continue
                    ok = res.method[j] != "none"
                    recs.append({"image": iid, "id": int(o["id"]), "class": o["class"],
                                 "level": o.get("level", "?"), "method": str(res.method[j]),
                                 "true_m": gt[1], "est_m": float(res.distance_m[j]) if ok else None,
                                 "err_m": float(res.distance_m[j] - gt[1]) if ok else None,
                                 "sq_m2": float(np.sum((est_xy[j] - gt[0]) ** 2)) if ok else None,
                                 "box": [int(x) for x in o["box"]]})
    finally:
        store.close()
    return _distance_report(recs, len(ids), skipped, mismatched, settings or {})


def _distance_report(recs: list[dict], n_images: int, skipped: int, mismatched: int, settings: dict) -> dict:
    """Tables (per class, occlusion level, method, true range) and the JSON line."""
    import numpy as np

    def stats(rs: list[dict]) -> dict:
        got = [r for r in rs if r["sq_m2"] is not None]
        sq = np.array([r["sq_m2"] for r in got])
        err = np.array([r["err_m"] for r in got])
        return {"n": len(rs), "no_distance": len(rs) - len(got),
                "floor_plane": sum(r["method"] == "floor_plane" for r in rs),
                "mean_err_m": float(err.mean()) if len(err) else None,
                "median_abs_err_m": float(np.median(np.abs(err))) if len(err) else None,
                "p95_abs_err_m": float(np.percentile(np.abs(err), 95)) if len(err) else None,
                "position_mse_m2": float(sq.mean()) if len(sq) else None}

    click.echo(f"distance experiment: true boxes of {n_images} synthetic frames vs the re-rendered scene "
               f"(nearest visible point of each object); {skipped} objects with nothing measurable, "
               f"{mismatched} frames not reproducible, skipped")
    groups: dict[str, dict[str, list]] = {"class": {}, "occlusion": {}, "method": {}, "range": {}}
    for r in recs:
        groups["class"].setdefault(r["class"], []).append(r)
        groups["occlusion"].setdefault(f"occlusion {r['level']}", []).append(r)
        groups["method"].setdefault(f"method {r['method']}", []).append(r)
        groups["range"].setdefault(_bin_of(r["true_m"]), []).append(r)
        if r["true_m"] < 10:
            groups["range"].setdefault("range <10 m (reach)", []).append(r)
    click.echo(f"{'group':18s} {'n':>5s} {'no dist':>7s} {'floor':>6s} {'mean err m':>10s} "
               f"{'median |err|':>12s} {'p95 |err|':>9s} {'pos MSE m2':>10s}")
    out: dict[str, dict] = {}
    nan = float("nan")
    for g in groups.values():
        for k in sorted(g):
            st = stats(g[k])
            out[k] = st
            click.echo(f"{k:18s} {st['n']:5d} {st['no_distance']:7d} {st['floor_plane']:6d} "
                       f"{st['mean_err_m'] if st['mean_err_m'] is not None else nan:10.3f} "
                       f"{st['median_abs_err_m'] if st['median_abs_err_m'] is not None else nan:12.3f} "
                       f"{st['p95_abs_err_m'] if st['p95_abs_err_m'] is not None else nan:9.3f} "
                       f"{st['position_mse_m2'] if st['position_mse_m2'] is not None else nan:10.4f}")
    got = [r for r in recs if r["sq_m2"] is not None]
    sq = np.sort([r["sq_m2"] for r in got])
    overall = float(sq.mean()) if len(sq) else None
    keep = int(np.floor(0.95 * len(sq)))
    trimmed = float(sq[:keep].mean()) if keep else None
    err = np.abs([r["err_m"] for r in got])
    med = float(np.median(err)) if len(err) else None
    within = float(np.mean(err <= 0.25)) if len(err) else None
    click.echo(f"overall 3D (floor-plane) position MSE, all {len(sq)} boxes with a distance: "
               f"{overall if overall is None else round(overall, 4)} m^2 (goal <= 0.02; seed 002: 0.084 with stereo)")
    click.echo(f"  without the worst 5% ({len(sq) - keep} boxes): {trimmed if trimmed is None else round(trimmed, 4)} m^2; "
               f"median position sq. error {float(np.median(sq)) if len(sq) else nan:.4f} m^2")
    if med is not None:
        click.echo(f"median |distance error| {med:.3f} m; within 0.25 m: {100 * within:.1f}%")
    worst = sorted(got, key=lambda r: -r["sq_m2"])[: max(5, len(sq) - keep)]
    click.echo("worst boxes (image, class, occlusion, method, true m, estimated m, sq. error m^2):")
    for r in worst[:10]:
        click.echo(f"  {r['image']:5d} {r['class']:16s} {r['level']:6s} {r['method']:11s} "
                   f"{r['true_m']:6.2f} {r['est_m']:6.2f} {r['sq_m2']:8.3f}")
    per_class = {k: v for k, v in out.items() if not k.startswith(("occlusion", "method", "range"))}
    result = {"per_class": {**per_class, **{k: v for k, v in out.items() if k.startswith("occlusion")}},
              "per_method": {k: v for k, v in out.items() if k.startswith("method")},
              "per_range": {k: v for k, v in out.items() if k.startswith("range")},
              "position_mse_m2": overall, "position_mse_without_worst5pct_m2": trimmed,
              "median_abs_err_m": med, "within_25cm": within, "boxes": len(recs),
              "no_distance": len(recs) - len(got), "skipped": skipped, "not_reproducible": mismatched,
              "worst": [{k: r[k] for k in ("image", "class", "level", "method", "true_m", "est_m", "sq_m2")}
                        for r in worst[:5]],
              "settings": settings}
    click.echo(json.dumps(result))
    return result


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
