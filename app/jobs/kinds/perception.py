"""Perception job kinds: `distance` (safe distance of a run's detections), `stixels` (run a
StixelNet over images, store its rows beside the human ones) and `stixel_finetune` (train or
fine-tune StixelNet from stixel labels, resumable).

Each kind is a thin wrapper around a plain function taking the store and callbacks, so the CLI
(`hazardnav distance`, `hazardnav stixels ...`) runs the same code in-process with a tqdm bar.

Camera mount per image: `meta["camera_mount"]` (or `meta["mount"]`) = {height, pitch, forward}
in metres / radians, else the job's `mount` param, else CameraMount() defaults. Positions stored
on detections (x, y, z) are in the map frame when the image has a pose, else in the robot base
frame; the job result says which frame each count used.
"""

from __future__ import annotations

import shutil
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from app.jobs.context import JobContext, JobFailed
from app.jobs.perception_params import DISTANCE, STIXEL_FINETUNE, STIXELS
from app.jobs.registry import job_kind

Progress = Callable[[float, str], None]
Log = Callable[[str], None]


def _noop_progress(_f: float, _m: str = "") -> None:
    return None


def _noop_log(_line: str) -> None:
    return None


# ---------------------------------------------------------------------------------- helpers


def camera_mount_for(image: dict, override: dict | None = None):
    """The image's CameraMount: job override > the mount its meta records > defaults (a
    distance on a guessed mount is still useful; the stixel depth channel refuses one)."""
    from inference.camera import CameraMount, recorded_mount

    src = override or recorded_mount(image.get("meta")) or {}
    try:
        return CameraMount.from_dict(src)
    except ValueError as e:
        raise JobFailed(f"image {image.get('id')}: {e}") from None


def pose_for(image: dict):
    """The image's robot pose (map frame) as a Pose2D, None when the store has none."""
    from inference.camera import Pose2D

    p = image.get("pose")
    return None if p is None or p[0] is None else Pose2D(float(p[0]), float(p[1]), float(p[2]))


def distance_settings_from(params: dict):
    """DistanceSettings from job params: any of its fields by name (inference/distance.py
    documents each; lists for the class tuples), zones as red_m, yellow_m,
    footprint_radius_m, and layer_scorer: false for the rules alone (a null value means
    "the default" here, so layer_weights cannot be switched off by itself). Each value is
    cast to its field's type, taken from the default, so a setting added to
    DistanceSettings is settable from a job without a change here."""
    import dataclasses

    from inference.distance import DistanceError, DistanceSettings, ZoneSettings

    z = {k: float(params[k]) for k in ("red_m", "yellow_m", "footprint_radius_m") if params.get(k) is not None}
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(DistanceSettings):
        value = params.get(f.name)
        if f.name == "zones" or value is None:
            continue
        default = f.default
        try:
            if isinstance(default, tuple):
                kw[f.name] = tuple(value)
            elif isinstance(default, (bool, int, float, str)):
                kw[f.name] = type(default)(value)
            else:
                kw[f.name] = value
        except (TypeError, ValueError):
            raise JobFailed(f"distance setting {f.name}: {value!r} is not a "
                            f"{type(default).__name__}") from None
    scorer = params.get("layer_scorer")
    if scorer is not None:
        if not isinstance(scorer, bool):
            raise JobFailed(f"distance setting layer_scorer: {scorer!r} is not true or false")
        if not scorer:
            kw["layer_weights"] = None
    try:
        return DistanceSettings(zones=ZoneSettings(**z), **kw)
    except DistanceError as e:
        raise JobFailed(str(e)) from None


# ---------------------------------------------------------------------------------- distance


def run_distance(store: Any, run_id: int, params: dict | None = None,
                 progress: Progress = _noop_progress, log: Log = _noop_log) -> dict:
    """Fill distance, method, reason, 3D position, bearing and zone into every detection of
    `run_id`. All rows are written in one transaction at the end (a crash leaves none)."""
    from inference.depth import DepthRange, to_metres
    from inference.distance import METHOD_NONE, estimate_distances
    from inference.intrinsics_io import IntrinsicsError, from_store, load_intrinsics

    params = dict(params or {})
    settings = distance_settings_from(params)
    rng = DepthRange(float(params.get("min_depth_m", 0.2)), float(params.get("max_depth_m", 10.0)))
    store.runs.get(run_id)  # NotFound names the run
    dets = store.detections.of_run(run_id)
    by_image: dict[int, list[dict]] = defaultdict(list)
    for d in dets:
        by_image[int(d["image_id"])].append(d)
    updates: list[tuple[int, dict]] = []
    methods: Counter = Counter()
    zones: Counter = Counter()
    frames: Counter = Counter()
    per_class: dict[str, list[float]] = defaultdict(list)
    masked = 0
    n_img = len(by_image)
    given_file = params.get("intrinsics_file")  # one file for every image (--intrinsics)
    given: dict[tuple[int, int], Any] = {}
    for k, (iid, rows) in enumerate(sorted(by_image.items())):
        img = store.images.get(iid)
        reason = None
        if given_file:  # a bad file is the user's error: it stops the run, naming the file
            size = (int(img["width"]), int(img["height"]))
            if size not in given:
                given[size] = load_intrinsics(given_file, *size)
            intr = given[size]
        else:
            try:
                intr = from_store(img.get("intrinsics"), f"image {iid} intrinsics")
            except IntrinsicsError as e:
                reason = str(e)
        raw = store.images.load_depth(iid) if reason is None else None
        if reason is None and raw is None:
            reason = "image has no depth"
        if reason is not None:
            for d in rows:
                updates.append((d["id"], {"distance_m": None, "distance_method": METHOD_NONE,
                                          "distance_reason": reason, "x": None, "y": None, "z": None,
                                          "bearing": None, "zone": None}))
                methods[METHOD_NONE] += 1
            continue
        if raw.shape != (intr.height, intr.width):
            # intrinsics describe another resolution: scale them to the depth image
            intr = intr.scaled(raw.shape[1] / intr.width, raw.shape[0] / intr.height)
        depth = to_metres(raw, scale=float(img.get("depth_scale") or 1000.0), valid=rng)
        mount = camera_mount_for(img, params.get("mount"))
        pose = pose_for(img)
        boxes = np.array([[d["x1"], d["y1"], d["x2"], d["y2"]] for d in rows], float)
        classes = [d.get("class_name") or "" for d in rows]
        # a detection with an instance mask is read inside it (inference.distance.mask_read);
        # a stored mask is checked against the depth image's size, a bad one read as no mask
        masks = [_checked_mask(d, depth.shape) for d in rows] if settings.use_masks else None
        res = estimate_distances(boxes, classes, depth, intr, mount, settings, masks=masks)
        if masks is not None:
            masked += sum(m is not None for m in masks)
        pts = pose.base_to_map(res.point_base) if pose is not None else res.point_base
        frames["map" if pose is not None else "base"] += len(rows)
        for j, d in enumerate(rows):
            r = res.row(j)
            ok = r["distance_method"] != METHOD_NONE
            updates.append((d["id"], {
                "distance_m": r["distance_m"], "distance_method": r["distance_method"],
                "distance_reason": r["distance_reason"],
                "x": float(pts[j, 0]) if ok else None, "y": float(pts[j, 1]) if ok else None,
                "z": float(pts[j, 2]) if ok else None, "bearing": r["bearing"],
                "zone": r["zone"] if r["zone"] in ("red", "yellow", "green") else None,
            }))
            methods[r["distance_method"]] += 1
            zones[r["zone"]] += 1
            if ok:
                per_class[classes[j]].append(r["distance_m"])
        progress((k + 1) / max(1, n_img), f"image {k + 1}/{n_img}")
    store.detections.update_many(updates)
    log(f"distance: {len(updates)} detections on {n_img} images ({masked} read inside their mask); "
        f"methods {dict(methods)}; zones {dict(zones)}")
    return {
        "run_id": run_id, "images": n_img, "detections": len(updates), "masked": masked,
        "methods": dict(methods), "zones": dict(zones), "frames": dict(frames),
        "per_class_median_m": {c: float(np.median(v)) for c, v in sorted(per_class.items())},
    }


def _checked_mask(det: dict, shape: tuple[int, ...]) -> dict | None:
    """The detection's stored mask ("mask": polygons and/or RLE, labeling.masks) when it fits
    the depth image (an RLE made for another resolution would mark the wrong pixels), else
    None: the box is then read without it."""
    from labeling.errors import ValidationError
    from labeling.masks import check_mask

    m = det.get("mask")
    if m is None:
        return None
    if isinstance(m, str):  # (a store that hands back the column's JSON text)
        import json

        m = json.loads(m)
    try:
        return check_mask(m, int(shape[1]), int(shape[0]), f"detection {det.get('id')} mask")
    except ValidationError:
        return None


@job_kind("distance", schema=DISTANCE)
def distance_job(ctx: JobContext, params: dict) -> dict:
    """Params: run_id (required); optional DistanceSettings fields (statistic, percentile,
    inner_fraction, red_m, yellow_m, footprint_radius_m, ...), mount {height, pitch, forward},
    intrinsics_file (a file in any form inference.intrinsics_io.load_intrinsics reads, used
    instead of each image's own), min_depth_m / max_depth_m, use_masks (default true: a
    detection carrying a "mask" is read inside it). Result: counts per method and zone, and
    how many detections were read inside their mask."""
    if params.get("run_id") is None:
        raise JobFailed("param 'run_id' is required")
    return run_distance(ctx.store, int(params["run_id"]), params, ctx.progress, ctx.log)


# ---------------------------------------------------------------------------------- stixels


def checkpoint_path(store: Any, model: dict) -> Path:
    """Where a model row's checkpoint lives (absolute, or relative to the store's media)."""
    ck = model.get("checkpoint")
    if not ck:
        raise JobFailed(f"model {model['id']} has no checkpoint file")
    p = Path(ck)
    if not p.is_absolute():
        p = Path(store.media_dir) / p
    if not p.is_file():
        raise JobFailed(f"model {model['id']}: checkpoint {p} is missing")
    return p


def stixel_model_for(store: Any, model_id: int | None):
    """(model row, StixelNet) for `model_id`, or the active stixels model."""
    from inference.stixels.train import load_checkpoint

    row = store.models.get(int(model_id)) if model_id is not None else store.models.active("stixels")
    if row is None:
        raise JobFailed("no stixels model given and none is active (train one: hazardnav stixels train)")
    if row["task"] != "stixels":
        raise JobFailed(f"model {row['id']} is a {row['task']} model, not a stixels model")
    net, _ = load_checkpoint(checkpoint_path(store, row))
    return row, net


def _image_ids(store: Any, params: dict) -> list[int]:
    if params.get("image_ids"):
        return [int(i) for i in params["image_ids"]]
    return [int(i) for i in store.images.ids(split=params.get("split"))]


def run_stixels(store: Any, params: dict, progress: Progress = _noop_progress, log: Log = _noop_log) -> dict:
    """Predict stixel rows for images and store them with source 'model:<id>'. A depth-input
    model reads each image's depth (and, for "floor_ratio", its mount and intrinsics) beside
    the RGB; images without them are skipped and named in the log, like mis-sized ones."""
    from inference.stixels.data import depth_view
    from inference.stixels.model import StixelError, predict_rows

    row, net = stixel_model_for(store, params.get("model_id"))
    cfg = net.config
    ids = _image_ids(store, params)
    thr = params.get("threshold")
    source = f"model:{row['id']}"
    run_id = store.runs.add(row["id"], "stixels", params={k: v for k, v in params.items() if k != "image_ids"})
    free = obstacles = skipped = no_depth = 0
    batch = max(1, int(params.get("batch_frames", 8)))
    todo: list[tuple[int, np.ndarray]] = []
    views: list[tuple] = []  # per frame in `todo`: (depth m, mount, intrinsics) for a depth-input model

    def flush() -> None:
        nonlocal free, obstacles
        kw = {}
        if views:
            kw = {"depth": [v[0] for v in views], "mount": [v[1] for v in views], "intrinsics": [v[2] for v in views]}
        preds = predict_rows(net, [f for _, f in todo], None if thr is None else float(thr), **kw)
        for (iid, _), p in zip(todo, preds, strict=True):
            rows = p.as_store_rows()
            store.stixels.replace(iid, rows, stripe_width=cfg.stripe_width, source=source)
            free += sum(r is None for r in rows)
            obstacles += sum(r is not None for r in rows)
        todo.clear()
        views.clear()

    for k, iid in enumerate(ids):
        rgb = store.images.load_rgb(iid)
        if rgb.shape[:2] != (cfg.image_height, cfg.image_width):
            skipped += 1
            log(f"image {iid}: {rgb.shape[1]}x{rgb.shape[0]}, model expects {cfg.image_width}x{cfg.image_height}; skipped")
            continue
        if cfg.depth_input != "none":
            try:
                view = depth_view(store, iid, cfg)
                if view[0].shape != rgb.shape[:2]:
                    raise StixelError(f"image {iid}: depth is {view[0].shape[1]}x{view[0].shape[0]}, "
                                      f"RGB {rgb.shape[1]}x{rgb.shape[0]}")
            except StixelError as e:
                skipped += 1
                no_depth += 1
                log(f"{e}; skipped")
                continue
            views.append(view)
        todo.append((iid, rgb))
        if len(todo) >= batch:
            flush()
        progress((k + 1) / max(1, len(ids)), f"image {k + 1}/{len(ids)}")
    if todo:
        flush()
    result = {"model_id": row["id"], "run_id": run_id, "source": source, "images": len(ids) - skipped,
              "skipped": skipped, "obstacle_stripes": obstacles, "free_stripes": free}
    if cfg.depth_input != "none":
        result["depth_input"] = cfg.depth_input
        result["skipped_no_depth"] = no_depth
    store.runs.finish(run_id, metrics=result)
    log(f"stixels: {result}")
    return result


@job_kind("stixels", schema=STIXELS)
def stixels_job(ctx: JobContext, params: dict) -> dict:
    """Params: model_id (default: the active stixels model), image_ids or split, threshold,
    batch_frames. Stores rows with source 'model:<id>'."""
    return run_stixels(ctx.store, params, ctx.progress, ctx.log)


def _config_from(params: dict, base=None):
    from inference.stixels.model import StixelConfig, StixelError

    d = base.to_dict() if base is not None else {}
    for k in ("h_min", "h_max", "stripe_width", "n_bins", "threshold", "readout", "dropout", "image_width",
              "image_height", "context_cols", "frame_context", "frame_encoder", "depth_input"):
        if params.get(k) is not None:
            d[k] = params[k]
    for k in ("conv", "fc"):
        if params.get(k) is not None:
            d[k] = params[k]
    try:
        return StixelConfig.from_dict(d) if d else StixelConfig()
    except (StixelError, TypeError) as e:
        raise JobFailed(f"stixel settings: {e}") from None


def run_stixel_training(store: Any, params: dict, work_dir: Path, progress: Progress = _noop_progress,
                        log: Log = _noop_log, job_id: int | None = None) -> dict:
    """Train (or fine-tune from `parent_id`) on the store's stixel labels; resumable from
    work_dir; records the model, and activates it when `promote` and it beats the active one."""
    from inference.stixels.data import load_stixel_data
    from inference.stixels.evaluate import choose_threshold, evaluate_model
    from inference.stixels.model import StixelConfig, StixelError
    from inference.stixels.train import (
        TrainSettings,
        load_checkpoint,
        save_checkpoint,
        train_stixelnet,
    )

    source = params.get("source", "human")
    parent = None
    init_state = None
    if params.get("parent_id") is not None:
        parent, pnet = stixel_model_for(store, int(params["parent_id"]))
        want = params.get("depth_input")
        if want is not None and want != pnet.config.depth_input:  # a fine-tune keeps its parent's input
            raise JobFailed(f"depth_input {want!r} differs from parent model {parent['id']}'s "
                            f"{pnet.config.depth_input!r}: fine-tuning keeps the parent's input")
        cfg = _config_from({k: params.get(k) for k in ("threshold", "readout")}, pnet.config)
        init_state = pnet.state_dict()
    else:
        cfg = _config_from(params)
    train_ids = store.stixels.image_ids(source=source, split=params.get("train_split", "train"))
    val_ids = store.stixels.image_ids(source=source, split=params.get("val_split", "val"))
    if not train_ids:
        raise JobFailed(f"no images in split '{params.get('train_split', 'train')}' have stixel labels from source '{source}'")
    progress(0.0, f"loading {len(train_ids)} train / {len(val_ids)} val images")
    jitter = params.get("mount_jitter")
    if jitter is not None:
        try:  # [height m, pitch degrees], as the CLI takes it
            if not isinstance(jitter, list | tuple) or len(jitter) != 2:
                raise TypeError
            dh, dp = (float(v) for v in jitter)
        except (TypeError, ValueError):
            raise JobFailed(f"mount_jitter must be [height m, pitch degrees], got {jitter!r}") from None
        if dh < 0 or dp < 0:
            raise JobFailed(f"mount_jitter half-ranges must be >= 0, got {jitter!r}")
        if cfg.depth_input != "floor_ratio" and (dh or dp):
            raise JobFailed(f"mount_jitter applies to depth_input 'floor_ratio' only (this model: {cfg.depth_input!r})")
        jitter = (dh, float(np.radians(dp)))
    try:
        train = load_stixel_data(store, train_ids, cfg, source, mount_jitter=jitter,
                                 seed=int(params.get("seed") or 0))
        val = load_stixel_data(store, val_ids, cfg, source) if val_ids else None
    except StixelError as e:  # e.g. a depth-input model and an image without depth: say which
        raise JobFailed(str(e)) from None
    ts_kw = {k: params[k] for k in ("iterations", "batch_size", "lr", "weight_decay", "eval_every",
                                     "checkpoint_every", "seed", "threads", "free_weight", "free_fraction",
                                     "select", "select_margin", "mirror", "photometric", "bottom_weight")
             if params.get(k) is not None}
    for k in ("iterations", "batch_size", "eval_every", "checkpoint_every", "seed", "threads"):
        # counts: the Jobs page's number fields send 2000.0 for 2000; 2.5 iterations is refused
        v = ts_kw.get(k)
        if isinstance(v, float):
            if not v.is_integer():
                raise JobFailed(f"{k} must be a whole number, got {v}")
            ts_kw[k] = int(v)
    try:
        ts = TrainSettings(**ts_kw)
    except (TypeError, StixelError) as e:
        raise JobFailed(f"training settings: {e}") from None
    log(f"training StixelNet on {len(train)} images ({int(np.isfinite(train.labels).sum())} labelled stripes), "
        f"val {0 if val is None else len(val)}; {ts}")
    res = train_stixelnet(train, val, work_dir, ts, cfg, init_state,
                          progress=lambda f, m: progress(0.02 + 0.93 * f, m), log=log)
    # keep the best checkpoint beside the store's media (the job folder may be cleaned)
    rel = Path("models") / f"stixelnet_{job_id or 'cli'}_{int(res.best_path.stat().st_mtime)}.pt"
    dest = Path(store.media_dir) / rel
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(res.best_path, dest)
    res_metrics = res.metrics
    if params.get("tune_threshold") and val is not None and len(val):
        # the free/obstacle threshold is a setting of the trained model: pick it on val (never
        # test) and store it in the checkpoint's config, so eval/predict use it
        best_net, ck = load_checkpoint(dest)
        thr, sweep = choose_threshold(best_net, val)
        ck["config"] = {**ck["config"], "threshold": thr}
        ck["threshold_sweep"] = sweep
        save_checkpoint(dest, ck)
        cfg = StixelConfig.from_dict(ck["config"])
        best_net.config = cfg
        res_metrics = evaluate_model(best_net, val)
        log(f"threshold {thr:g} chosen on val ({len(val)} images)")
    metrics = {k: v for k, v in res_metrics.items() if k != "zones"}
    metrics["zones"] = res_metrics.get("zones")
    metrics["threshold"] = cfg.threshold
    model_id = store.models.add("stixels", "stixelnet", None, [], str(rel),
                               name=params.get("name") or ("stixelnet-finetune" if parent else "stixelnet"),
                               metrics=metrics, config={"model": cfg.to_dict(), "train": ts_kw, "source": source},
                               parent_id=None if parent is None else parent["id"], job_id=job_id)
    promoted = False
    if params.get("promote", True):
        active = store.models.active("stixels")
        if active is None:
            promoted = True
        elif val is not None and len(val):
            try:
                _, anet = stixel_model_for(store, active["id"])
                aval = val
                if anet.config.depth_input not in ("none", cfg.depth_input):
                    # the active model reads another depth channel: score it on its own input
                    aval = load_stixel_data(store, val_ids, anet.config, source)
                theirs = evaluate_model(anet, aval).get("within") or 0.0
            except (JobFailed, StixelError):
                theirs = -1.0
            promoted = (metrics.get("within") or 0.0) > theirs
        if promoted:
            store.models.activate(model_id)
    progress(1.0, "done")
    out = {"model_id": model_id, "promoted": promoted, "resumed_from": res.resumed_from,
           "iterations": res.iterations, "checkpoint": str(rel),
           **{k: metrics.get(k) for k in ("within", "mse_px2", "missed", "false_alarm", "n", "threshold")}}
    log(f"stixel training: {out}")
    return out


@job_kind("stixel_finetune", schema=STIXEL_FINETUNE)
def stixel_finetune_job(ctx: JobContext, params: dict) -> dict:
    """Params: source (label source, default 'human'), train_split/val_split, parent_id
    (fine-tune from that model; else a fresh network with h_min, h_max, n_bins, conv, fc ...),
    iterations, batch_size, lr, eval_every, checkpoint_every, seed, free_weight, free_fraction,
    readout ("bin" or "pl"), context_cols, frame_context (width of the frame context vector,
    0 = off), frame_encoder ("band" or "stripes"), depth_input ("none", "floor_ratio" or
    "depth": an extra input channel from each image's depth; needs depth on every image),
    mount_jitter ([height m, pitch degrees]: training-only error drawn per image into the mount
    the "floor_ratio" channel is computed with), tune_threshold (pick the free threshold on
    val), promote (default true), name. Resumes from the job folder's last.pt after a re-queue."""
    return run_stixel_training(ctx.store, params, ctx.work_dir, ctx.progress, ctx.log, ctx.job_id)
