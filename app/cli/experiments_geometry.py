"""`hazardnav experiment distance|tracking`: the geometry reference experiments. Each
rebuilds the simulator's worlds for its frames, so the ground truth is the simulated scene
itself, and prints a table plus one JSON line of figures.
"""

from __future__ import annotations

import json

import click

from app.cli.main import CliContext, pass_ctx
from app.cli.perception import _ensure_synthetic, _experiment_group
from app.cli.progress import fraction_bar


def register(cli: click.Group) -> None:
    experiment = _experiment_group(cli)

    @experiment.command("tracking")
    @click.option("--frames", type=int, default=200, show_default=True, help="Frames of the robot run.")
    @click.option("--seed", type=int, default=0, show_default=True,
                  help="World and route seed of the simulated run.")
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
    @click.option("--statistic", type=click.Choice(["percentile", "median", "layer"]), default="percentile", show_default=True,
                  help="Robust statistic of the valid depth in a box's inner region.")
    @click.option("--percentile", type=float, default=20.0, show_default=True,
                  help="Which depth percentile, with --statistic percentile.")
    @pass_ctx
    def experiment_distance(ctx: CliContext, images: int, seed: int, statistic: str, percentile: float) -> None:
        """Reference: distance/3D position of ground-truth boxes vs the simulator's objects."""
        distance_experiment(ctx, images, seed, {"statistic": statistic, "percentile": percentile})


def _visible_contact(polygons, box, intr, mount, pose, step: float = 0.02):
    """Ground truth for one object: the point of its floor footprint's boundary nearest the
    camera among those that project inside the box's columns and in front of the camera (the
    object's floor contact the box can see), and its horizontal distance from the camera.
    None when no footprint point falls in the box (an object seen only above its base)."""
    import numpy as np

    from inference.camera import project

    pts = []
    for poly in polygons:
        q = np.asarray(poly, float)
        for a, b in zip(q, np.roll(q, -1, axis=0), strict=True):
            n = max(2, int(np.ceil(np.hypot(*(b - a)) / step)))
            t = np.linspace(0, 1, n, endpoint=False)[:, None]
            pts.append(a + (b - a) * t)
    if not pts:
        return None
    xy = np.concatenate(pts)
    base = pose.map_to_base(np.column_stack([xy, np.zeros(len(xy))]))
    u, v, z = project(intr, mount.base_to_optical(base))
    ok = (z > 0.05) & (u >= box[0]) & (u <= box[2]) & (v >= 0) & (v <= intr.height)
    if not ok.any():
        return None
    cam = mount.translation()
    d = np.hypot(base[:, 0] - cam[0], base[:, 1] - cam[1])
    k = int(np.flatnonzero(ok)[np.argmin(d[ok])])
    return xy[k], float(d[k])


def distance_experiment(ctx: CliContext, images: int, seed: int, settings: dict | None = None) -> dict:
    """Distance and 3D position of every ground-truth box vs the simulator's objects.

    Ground truth per object: the point of its floor footprint nearest the camera within the
    box's columns (what a safety distance is about, and what the box can see), from the world
    rebuilt from the frame's world seed; walking people at the frame's time. Estimated:
    estimate_distances on the true box, in the map frame. Reported per class and per
    occlusion level (an occluder inside a box pulls a low percentile towards itself).
    """
    import numpy as np

    from app.jobs.kinds.perception import _pose_for, camera_mount_for, distance_settings_from
    from inference.depth import to_metres
    from inference.distance import estimate_distances
    from inference.intrinsics_io import from_store
    from maps.sim.world import build_world

    dset = distance_settings_from(settings or {})
    store = ctx.open_store()
    worlds: dict[int, object] = {}
    per: dict[str, dict[str, list]] = {}
    skipped = 0
    try:
        _ensure_synthetic(store, images, seed)
        ids = store.image_ids(source="synthetic")
        for iid in ids:
            img = store.image(iid)
            meta = img.get("meta") or {}
            objs = [o for o in meta.get("objects", []) if o.get("visible_px", 0) >= 40]
            if not objs or meta.get("world_seed") is None:
                continue
            ws = int(meta["world_seed"])
            if ws not in worlds:
                worlds[ws] = build_world(ws)
            world = worlds[ws]
            people = {p.id: p for p in world.people(float(meta.get("plan", {}).get("time", 0.0)))}
            intr = from_store(img["intrinsics"])
            mount = camera_mount_for(img)
            pose = _pose_for(img)
            depth = to_metres(store.load_depth(iid), scale=float(img["depth_scale"] or 1000.0))
            boxes = np.array([o["box"] for o in objs], float)
            boxes[:, 2:] += 1  # the sim's boxes are inclusive pixel bounds
            res = estimate_distances(boxes, [o["class"] for o in objs], depth, intr, mount, dset)
            est_xy = pose.base_to_map(res.point_base)[:, :2]
            for j, o in enumerate(objs):
                try:
                    so = world.object(int(o["id"]))
                except KeyError:
                    so = people.get(int(o["id"]))
                if so is None or not so.footprints:
                    skipped += 1
                    continue
                contact = _visible_contact(so.footprints, boxes[j], intr, mount, pose)
                if contact is None:
                    skipped += 1
                    continue
                gt, gt_d = contact
                for key in (o["class"], f"occlusion {o.get('level', '?')}"):
                    d = per.setdefault(key, {"err": [], "sq": [], "methods": [], "none": []})
                    d["methods"].append(str(res.method[j]))
                    if res.method[j] == "none":
                        d["none"].append(1)
                        continue
                    d["err"].append(float(res.distance_m[j] - gt_d))
                    d["sq"].append(float(np.sum((est_xy[j] - gt) ** 2)))
    finally:
        store.close()
    click.echo(f"distance experiment: true boxes of {len(ids)} synthetic frames vs sim ground truth "
               f"(nearest visible footprint point); {skipped} objects without ground truth skipped")
    click.echo(f"{'class':16s} {'n':>5s} {'no dist':>7s} {'floor':>6s} {'mean err m':>10s} "
               f"{'median |err|':>12s} {'pos MSE m2':>10s}")
    all_sq, out = [], {}
    for c in sorted(per, key=lambda k: (k.startswith("occlusion"), k)):
        d = per[c]
        n = len(d["methods"])
        floor = sum(m == "floor_plane" for m in d["methods"])
        err = np.array(d["err"])
        mse = float(np.mean(d["sq"])) if d["sq"] else None
        if not c.startswith("occlusion"):
            all_sq += d["sq"]
        out[c] = {"n": n, "no_distance": len(d["none"]), "floor_plane": floor,
                  "mean_err_m": float(err.mean()) if len(err) else None,
                  "median_abs_err_m": float(np.median(np.abs(err))) if len(err) else None,
                  "position_mse_m2": mse}
        click.echo(f"{c:16s} {n:5d} {len(d['none']):7d} {floor:6d} "
                   f"{(err.mean() if len(err) else float('nan')):10.3f} "
                   f"{(np.median(np.abs(err)) if len(err) else float('nan')):12.3f} "
                   f"{(mse if mse is not None else float('nan')):10.4f}")
    overall = float(np.mean(all_sq)) if all_sq else None
    click.echo(f"overall 3D (floor-plane) position MSE: {overall if overall is None else round(overall, 4)} m^2 "
               "(goal <= 0.02; seed 002: 0.084 with stereo)")
    allerr = np.concatenate([np.abs(per[c]["err"]) for c in per if not c.startswith("occlusion")] or [np.zeros(0)])
    med = float(np.median(allerr)) if len(allerr) else None
    within = float(np.mean(allerr <= 0.25)) if len(allerr) else None
    click.echo(f"median |distance error| {med:.3f} m; within 0.25 m: {100 * within:.1f}%" if med is not None else "")
    result = {"per_class": out, "position_mse_m2": overall, "median_abs_err_m": med,
              "within_25cm": within, "skipped": skipped, "settings": settings or {}}
    click.echo(json.dumps(result))
    return result


def tracking_experiment(frames: int, seed: int, fps: float) -> dict:
    """People and hazards tracked along a simulated robot run, scored against the simulator.

    Detections are the frames' true boxes (so this measures geometry + tracking, not the
    detector); positions come from estimate_distances on the run's depth. Scored: identity
    switches per person (a person's detections joining a different track than before), how
    many tracks were started per object seen, and the confirmed person tracks' position error
    against the walkers' true positions.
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
    tracker = Tracker(TrackerSettings(dt_s=1.0 / fps))
    last_track: dict[int, int] = {}
    tracks_of: dict[int, set] = {}
    switches = 0
    person_err: list[float] = []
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
                kept = [o for o, g in zip(objs, ok, strict=True) if g]
            else:
                pts, kept = np.zeros((0, 2)), []
            step = tracker.step(pts, [o.cls for o in kept])
            n_det += len(kept)
            for o, tid in zip(kept, step.det_track_ids, strict=True):
                tracks_of.setdefault(o.id, set()).add(int(tid))
                if o.cls == "person" and o.id in last_track and last_track[o.id] != tid:
                    switches += 1
                last_track[o.id] = int(tid)
            truth = {int(p["id"]): (p["x"], p["y"]) for p in f.people}
            conf = {t.id: t for t in tracker.tracks()}
            for pid, tid in last_track.items():
                if pid in truth and tid in conf:
                    t = conf[tid]
                    person_err.append(float(np.hypot(t.x - truth[pid][0], t.y - truth[pid][1])))
            progress((k + 1) / frames, f"{len(tracker)} tracks")
    people_seen = [i for i in tracks_of if i in {w.id for w in world.walkers}]
    static_seen = [i for i in tracks_of if i not in people_seen]
    per_obj = [len(tracks_of[i]) for i in static_seen]
    err = np.array(person_err)
    out = {
        "frames": n_frames, "detections": n_det, "people_seen": len(people_seen),
        "person_id_switches": switches,
        "person_tracks_per_person": float(np.mean([len(tracks_of[i]) for i in people_seen])) if people_seen else None,
        "static_objects_seen": len(static_seen),
        "static_tracks_per_object": float(np.mean(per_obj)) if per_obj else None,
        "person_position_err_median_m": float(np.median(err)) if len(err) else None,
        "person_position_err_p90_m": float(np.percentile(err, 90)) if len(err) else None,
    }
    click.echo(f"tracking experiment: world {seed}, {n_frames} frames at {fps} fps, {n_det} detections (true boxes)")
    for k, v in out.items():
        click.echo(f"  {k:32s} {v if not isinstance(v, float) else round(v, 3)}")
    click.echo(json.dumps(out))
    return out
