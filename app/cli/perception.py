"""`hazardnav distance RUN_ID`, `hazardnav stixels train|eval|predict`, `hazardnav experiment
stixels|distance`: the perception commands. Thin: each opens the store and calls the same
function the job kind runs (app/jobs/kinds/perception.py), with a tqdm bar for progress.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from app.cli.main import CliContext, pass_ctx
from app.cli.progress import fraction_bar


def _zone_table(m: dict) -> str:
    lines = [f"{'zone':>4s} {'rows':>9s} {'n':>6s} {'within4':>8s} {'mse px2':>9s}"]
    for z in m.get("zones") or []:
        if not z["n"]:
            continue
        w = "-" if z["within"] is None else f"{100 * z['within']:.1f}%"
        e = "-" if z["mse_px2"] is None else f"{z['mse_px2']:.1f}"
        lines.append(f"{z['zone']:4d} {z['row_from']:9.0f} {z['n']:6d} {w:>8s} {e:>9s}")
    return "\n".join(lines)


def _summary(m: dict) -> str:
    def pct(v):
        return "-" if v is None else f"{100 * v:.1f}%"

    mse = m.get("mse_px2")
    return (f"stripes {m.get('n')}: within +-4 px {pct(m.get('within'))}, MSE "
            f"{'-' if mse is None else f'{mse:.1f}'} px^2, missed {pct(m.get('missed'))}, "
            f"false alarms {pct(m.get('false_alarm'))}")


def _experiment_group(cli: click.Group) -> click.Group:
    """`hazardnav experiment`, shared with other areas' experiments (get or create)."""
    grp = cli.commands.get("experiment")
    if isinstance(grp, click.Group):
        return grp

    @cli.group("experiment")
    def experiment() -> None:
        """Reference experiments: generate data, train, evaluate, print the table."""

    return experiment


def register(cli: click.Group) -> None:
    @cli.command("distance")
    @click.argument("run_id", type=int)
    @click.option("--statistic", type=click.Choice(["percentile", "median", "layer"]), default=None,
                  help="Robust statistic of the valid depth in a box's inner region.")
    @click.option("--percentile", type=float, default=None, help="Which percentile (default 20).")
    @click.option("--inner", "inner_fraction", type=float, default=None,
                  help="Central fraction of the box read (default 0.5).")
    @click.option("--red", "red_m", type=float, default=None, help="Red zone below this clearance (m).")
    @click.option("--yellow", "yellow_m", type=float, default=None, help="Yellow zone below this clearance (m).")
    @click.option("--footprint", "footprint_radius_m", type=float, default=None, help="Robot footprint radius (m).")
    @pass_ctx
    def distance(ctx: CliContext, run_id: int, **opts) -> None:
        """Safe distance, method, 3D position and zone for every detection of RUN_ID."""
        from app.jobs.kinds.perception import run_distance

        store = ctx.open_store(create=False)
        try:
            with fraction_bar(f"distance run {run_id}") as (progress, log):
                res = run_distance(store, run_id, {k: v for k, v in opts.items() if v is not None}, progress, log)
        finally:
            store.close()
        click.echo(f"{res['detections']} detections on {res['images']} images")
        click.echo(f"methods: {res['methods']}  zones: {res['zones']}")
        click.echo(json.dumps(res))

    @cli.group("stixels")
    def stixels() -> None:
        """StixelNet: train from stixel labels, evaluate, predict rows into the store."""

    @stixels.command("train")
    @click.option("--source", default="human", show_default=True, help="Stixel label source to train on.")
    @click.option("--iterations", type=int, default=3000, show_default=True,
                  help="Training iterations (one batch each).")
    @click.option("--batch-size", type=int, default=64, show_default=True,
                  help="Image stripes (columns) per iteration.")
    @click.option("--lr", type=float, default=1e-3, show_default=True,
                  help="Adam learning rate (divided by 10 after 70% of the iterations).")
    @click.option("--parent", "parent_id", type=int, default=None, help="Fine-tune from this stixels model.")
    @click.option("--h-min", type=int, default=None, help="Floor band top row (default 280).")
    @click.option("--h-max", type=int, default=None, help="Floor band bottom row (default 480).")
    @click.option("--bins", "n_bins", type=int, default=None, help="Row bins N (default 50).")
    @click.option("--threads", type=int, default=0, help="torch threads (0 = default).")
    @click.option("--free-weight", type=float, default=None,
                  help="Weight of the optional floor-only term (0 = PL-loss alone, seed 002).")
    @click.option("--work-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Checkpoint folder; an existing last.pt there is resumed.")
    @click.option("--no-promote", is_flag=True, help="Do not activate the new model.")
    @pass_ctx
    def train(ctx: CliContext, work_dir: Path | None, no_promote: bool, **opts) -> None:
        """Train StixelNet on the train split's labels, validate on val; records the model."""
        from app.jobs.kinds.perception import run_stixel_training

        store = ctx.open_store(create=False)
        try:
            wd = work_dir or Path(store.media_dir) / "stixel_train_cli"
            params = {k: v for k, v in opts.items() if v is not None}
            params["promote"] = not no_promote
            with fraction_bar("stixels train") as (progress, log):
                res = run_stixel_training(store, params, wd, progress, log)
        finally:
            store.close()
        click.echo(json.dumps(res))

    @stixels.command("eval")
    @click.option("--model", "model_id", type=int, default=None, help="Stixels model (default: active).")
    @click.option("--split", default="test", show_default=True,
                  help="Store split whose stixel labels are scored (train, val or test).")
    @click.option("--source", default="human", show_default=True, help="Label source to compare with.")
    @click.option("--threshold", type=float, default=None, help="Free below this probability (default: the model's).")
    @click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON only.")
    @pass_ctx
    def eval_cmd(ctx: CliContext, model_id: int | None, split: str, source: str, threshold: float | None,
                 as_json: bool) -> None:
        """Seed 002's metrics: per zone within +-4 px and MSE px^2, on SPLIT's labels."""
        from app.jobs.kinds.perception import stixel_model_for
        from inference.stixels.data import load_stixel_data
        from inference.stixels.evaluate import evaluate_model

        store = ctx.open_store(create=False)
        try:
            row, net = stixel_model_for(store, model_id)
            if threshold is not None:
                from dataclasses import replace

                net.config = replace(net.config, threshold=threshold)
            ids = store.stixel_image_ids(source=source, split=split)
            if not ids:
                raise click.ClickException(f"no images in split '{split}' have stixel labels from '{source}'")
            m = evaluate_model(net, load_stixel_data(store, ids, net.config, source))
        finally:
            store.close()
        if not as_json:
            click.echo(f"model {row['id']} on {len(ids)} {split} images: {_summary(m)}")
            click.echo(_zone_table(m))
        click.echo(json.dumps({k: v for k, v in m.items() if k != "zones"}))

    @stixels.command("predict")
    @click.option("--model", "model_id", type=int, default=None, help="Stixels model (default: active).")
    @click.option("--split", default=None, help="Only this split (default: all images).")
    @click.option("--threshold", type=float, default=None, help="Free below this probability.")
    @pass_ctx
    def predict(ctx: CliContext, model_id: int | None, split: str | None, threshold: float | None) -> None:
        """Store predicted rows (source 'model:<id>') beside the human ones."""
        from app.jobs.kinds.perception import run_stixels

        store = ctx.open_store(create=False)
        try:
            with fraction_bar("stixels predict") as (progress, log):
                res = run_stixels(store, {"model_id": model_id, "split": split, "threshold": threshold}, progress, log)
        finally:
            store.close()
        click.echo(json.dumps(res))

    experiment = _experiment_group(cli)

    @experiment.command("stixels")
    @click.option("--images", type=int, default=600, show_default=True, help="Synthetic frames to generate.")
    @click.option("--seed", type=int, default=0, show_default=True,
                  help="Seed for the synthetic frames and training.")
    @click.option("--iterations", type=int, default=4000, show_default=True,
                  help="StixelNet training iterations.")
    @click.option("--threads", type=int, default=0, help="torch threads (0 = default).")
    @click.option("--free-weight", type=float, default=0.0, show_default=True,
                  help="Optional floor-only term (0 = the PL-loss alone, as seed 002).")
    @pass_ctx
    def experiment_stixels(ctx: CliContext, images: int, seed: int, iterations: int, threads: int,
                           free_weight: float) -> None:
        """Reference: synthetic frames (sim ground-truth stixels) -> train -> test-split table."""
        stixels_experiment(ctx, images, seed, iterations, threads, free_weight)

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


# ---------------------------------------------------------------------------------- experiments


def _ensure_synthetic(store, images: int, seed: int) -> int:
    """Generate the synthetic benchmark into an empty store; reuse it when already there."""
    have = len(store.image_ids(source="synthetic"))
    if have:
        click.echo(f"reusing {have} synthetic images already in {store.path}", err=True)
        return have
    from maps.sim.dataset import generate_dataset

    with fraction_bar(f"generating {images} synthetic frames") as (progress, _log):
        generate_dataset(store, images, seed, progress=progress)
    return images


def stixels_experiment(ctx: CliContext, images: int, seed: int, iterations: int, threads: int,
                       free_weight: float = 0.0) -> dict:
    """Generate (or reuse) sim frames, train StixelNet on train/val, evaluate on test."""
    from app.jobs.kinds.perception import run_stixel_training, stixel_model_for
    from inference.stixels.data import load_stixel_data
    from inference.stixels.evaluate import evaluate_model

    store = ctx.open_store()
    try:
        _ensure_synthetic(store, images, seed)
        wd = Path(store.media_dir) / f"experiment_stixels_{iterations}_{free_weight:g}"
        params = {"iterations": iterations, "threads": threads, "seed": seed, "free_weight": free_weight,
                  "name": "stixelnet-experiment"}
        with fraction_bar("training StixelNet") as (progress, log):
            res = run_stixel_training(store, params, wd, progress, log)
        row, net = stixel_model_for(store, res["model_id"])
        ids = store.stixel_image_ids(source="human", split="test")
        m = evaluate_model(net, load_stixel_data(store, ids, net.config, "human"))
    finally:
        store.close()
    click.echo(f"StixelNet model {row['id']} ({iterations} iterations, free_weight {free_weight:g}), "
               f"test split, {len(ids)} images")
    click.echo(_summary(m))
    click.echo("goal: >= 90% within +-4 px and MSE <= 41.5 px^2 (seed 002: 85%, 41.51 px^2)")
    click.echo(_zone_table(m))
    out = {"model_id": row["id"], "test_images": len(ids), **{k: v for k, v in m.items() if k != "zones"}}
    click.echo(json.dumps(out))
    return out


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
