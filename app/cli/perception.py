"""`hazardnav distance RUN_ID`, `hazardnav stixels train|eval|predict`, `hazardnav experiment
stixels|distance`: the perception commands. Thin: each opens the store and calls the same
function the job kind runs (app/jobs/kinds/perception.py), with a tqdm bar for progress.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from app.cli.camera import camera_mount_options, mount_from_options, mount_meta
from app.cli.context import CliContext, pass_ctx
from app.cli.progress import fraction_bar
from app.cli.shared import EXPERIMENT_HELP, ensure_synthetic, shared_group

# defaults of `hazardnav experiment stixels` (docs/experiments.md): measured on the shared 2-core
# machine, see docs/experiments.md "Reference experiments"
EXPERIMENT = {"images": 2000, "iterations": 10000, "lr": 1e-3, "free_weight": 0.1, "filters": "32,64",
              "fc": "512,256", "readout": "bin", "context_cols": 2,
              "bottom_weight": 1.0, "frame_context": 0,
              "frame_encoder": "band", "batch_size": 64,
              # the depth channel, trained on mounts up to 4 cm / 1.5 degrees off: the model a
              # robot with a calibrated-but-not-exact mount can use (`--depth-input none` for RGB)
              "depth_input": "floor_ratio", "mount_jitter": "0.04,1.5"}


def _context_param(cols: int | None) -> dict:
    """`context_cols` as a job param, checked here so a bad value is a usage error."""
    if cols is None:
        return {}
    if cols < 0 or cols % 2:
        raise click.BadParameter(f"--context-cols must be even and >= 0, got {cols}")
    return {"context_cols": cols}


def _frame_param(width: int | None, encoder: str | None = None) -> dict:
    """`frame_context` (and its `frame_encoder`) as job params (None or 0 = off: left out, so
    the params, and the experiment's work folder named from them, are the ones from before
    the setting existed)."""
    if width is None or width == 0:
        return {}
    if width < 0:
        raise click.BadParameter(f"--frame-context must be >= 0, got {width}")
    return {"frame_context": width, **({} if encoder is None else {"frame_encoder": encoder})}


DEPTH_CHOICES = ["none", "floor_ratio", "depth"]


def _depth_param(kind: str | None) -> dict:
    """`depth_input` as a job param ("none" or unset: left out, so the params, and the
    experiment's work folder named from them, are the RGB model's from before it existed)."""
    return {} if kind in (None, "none") else {"depth_input": kind}


def _jitter_param(text: str | None) -> dict:
    """--mount-jitter 'DH,DPITCH' (metres, degrees) as the job's `mount_jitter` (unset or 0,0:
    left out, so the work folder named from the params stays the one without it)."""
    if text is None:
        return {}
    try:
        dh, dp = (float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"--mount-jitter needs HEIGHT_M,PITCH_DEG, got {text!r}") from None
    if dh < 0 or dp < 0:
        raise click.BadParameter(f"--mount-jitter half-ranges must be >= 0, got {text!r}")
    return {} if dh == dp == 0 else {"mount_jitter": [dh, dp]}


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


def _int_list(text: str | None, n: int, what: str) -> list[int] | None:
    """'32,64' -> [32, 64]; a clear error naming the option otherwise."""
    if text is None:
        return None
    try:
        vals = [int(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n or min(vals) < 1:
        raise click.BadParameter(f"{what} needs {n} positive integers separated by commas, got {text!r}")
    return vals


def _size_params(filters: str | None, kernels: str | None, fc: str | None) -> dict:
    """Network sizes from the CLI as job params (conv = ((f1, k1), (f2, k2)), fc = (h1, h2))."""
    out: dict = {}
    f = _int_list(filters, 2, "--filters")
    k = _int_list(kernels, 2, "--kernels")
    if f or k:
        f = f or [16, 32]
        k = k or [3, 3]
        out["conv"] = [[f[0], k[0]], [f[1], k[1]]]
    h = _int_list(fc, 2, "--fc")
    if h:
        out["fc"] = h
    return out




def register(cli: click.Group) -> None:
    @cli.command("distance")
    @click.argument("run_id", type=int)
    @click.option("--statistic", type=click.Choice(["contact", "percentile", "median", "layer"]),
                  default=None, help="How depth in a box becomes one distance (default contact: "
                  "the object's layer, bounded by the box's floor contact).")
    @click.option("--percentile", type=float, default=None, help="Which percentile (default 20).")
    @click.option("--inner", "inner_fraction", type=float, default=None,
                  help="Central fraction of the box read (default 0.5).")
    @click.option("--red", "red_m", type=float, default=None, help="Red zone below this clearance (m).")
    @click.option("--yellow", "yellow_m", type=float, default=None, help="Yellow zone below this clearance (m).")
    @click.option("--footprint", "footprint_radius_m", type=float, default=None, help="Robot footprint radius (m).")
    @click.option("--layer-scorer/--no-layer-scorer", default=None,
                  help="Re-choose each box's depth layer with the learned scorer (default on); off: the rules alone.")
    @click.option("--refuse-unreliable", is_flag=True, default=None,
                  help="No distance (with the reason) where the refusal predictor expects more than 1 m^2 "
                       "of squared position error (off by default: see docs/experiments.md).")
    @click.option("--intrinsics", "intrinsics_file", type=click.Path(exists=True, dir_okay=False), default=None,
                  help="Use these intrinsics for every image instead of its own (JSON fx/fy/cx/cy, K or "
                       "intrinsic_matrix, CameraInfo YAML, or a 3x3 matrix as text).")
    @click.option("--masks/--no-masks", "use_masks", default=None,
                  help="Read a detection that carries an instance mask inside its mask (default on); "
                       "off: every detection by its box alone.")
    @camera_mount_options
    @pass_ctx
    def distance(ctx: CliContext, run_id: int, camera_height: float | None, camera_pitch: float | None,
                 camera_forward: float | None, **opts) -> None:
        """Safe distance, method, 3D position and zone for every detection of RUN_ID.

        The camera mount is each image's own (a bag's, or the --camera options of `bag
        import`), else the default; --camera-height/--camera-pitch/--camera-forward here
        override it for every image of the run."""
        from app.jobs.kinds.perception import run_distance

        mount = mount_meta(mount_from_options(camera_height, camera_pitch, camera_forward))
        if mount is not None:
            opts["mount"] = mount
        store = ctx.open_store(create=False)
        try:
            with fraction_bar(f"distance run {run_id}") as (progress, log):
                res = run_distance(store, run_id, {k: v for k, v in opts.items() if v is not None}, progress, log)
        finally:
            store.close()
        click.echo(f"{res['detections']} detections on {res['images']} images, "
                   f"{res.get('masked', 0)} read inside their mask")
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
                  help="Weight of the optional floor-only term (0 = PL-loss alone, Macias-Garcia et al.).")
    @click.option("--filters", default=None, help="Filters of the two conv layers, e.g. 32,64 (default 16,32).")
    @click.option("--kernels", default=None, help="Kernel sizes of the two conv layers (default 3,3).")
    @click.option("--fc", default=None, help="Widths of the two hidden FC layers, e.g. 512,256 (default 256,128).")
    @click.option("--readout", type=click.Choice(["bin", "pl"]), default=None,
                  help="Row readout: best bin (issue's formula) or PL sub-bin row (default bin).")
    @click.option("--context-cols", type=int, default=None,
                  help="Full-resolution columns of context each side of a stripe's input (default 2).")
    @click.option("--frame-context", type=int, default=None,
                  help="Width of the frame context vector every stripe also sees (0 = off, the default).")
    @click.option("--frame-encoder", type=click.Choice(["band", "stripes"]), default=None,
                  help="Where the frame context comes from: a small conv over the whole band (band, the "
                       "default) or the stripes' own conv maps (stripes; trains on whole-frame batches).")
    @click.option("--depth-input", type=click.Choice(DEPTH_CHOICES), default=None,
                  help="Extra input channel from each image's depth: floor_ratio (measured / floor-plane depth) "
                       "or depth (metres / 8); needs depth (and, for floor_ratio, the camera mount) on every image. "
                       "Default none (RGB only).")
    @click.option("--mount-jitter", default=None,
                  help="HEIGHT_M,PITCH_DEG: with --depth-input floor_ratio, train on mounts off by up to this "
                       "(one uniform draw per training image; val keeps the recorded mount).")
    @click.option("--tune-threshold", is_flag=True, help="Pick the free threshold on the val split.")
    @click.option("--work-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Checkpoint folder; an existing last.pt there is resumed.")
    @click.option("--no-promote", is_flag=True, help="Do not activate the new model.")
    @pass_ctx
    def train(ctx: CliContext, work_dir: Path | None, no_promote: bool, filters: str | None, kernels: str | None,
              fc: str | None, tune_threshold: bool, context_cols: int | None, frame_context: int | None,
              frame_encoder: str | None, depth_input: str | None, mount_jitter: str | None, **opts) -> None:
        """Train StixelNet on the train split's labels, validate on val; records the model."""
        from app.jobs.kinds.perception import run_stixel_training

        sizes = {**_size_params(filters, kernels, fc), **_context_param(context_cols),
                 **_frame_param(frame_context, frame_encoder), **_depth_param(depth_input),
                 **_jitter_param(mount_jitter)}
        store = ctx.open_store(create=False)
        try:
            wd = work_dir or Path(store.media_dir) / "stixel_train_cli"
            params = {k: v for k, v in opts.items() if v is not None}
            params.update(sizes)
            params["tune_threshold"] = tune_threshold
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
    @click.option("--readout", type=click.Choice(["bin", "pl"]), default=None,
                  help="Row readout (default: the model's).")
    @click.option("--mount-offset", default=None,
                  help="HEIGHT_M,PITCH_DEG added to every image's camera mount (a floor_ratio model): how "
                       "the model fares when the mount it is given is that far off.")
    @click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON only.")
    @pass_ctx
    def eval_cmd(ctx: CliContext, model_id: int | None, split: str, source: str, threshold: float | None,
                 readout: str | None, mount_offset: str | None, as_json: bool) -> None:
        """Macias-Garcia et al.'s metrics: per zone within +-4 px and MSE px^2, on SPLIT's labels."""
        offset = None
        if mount_offset is not None:
            try:
                dh, dp = (float(v) for v in mount_offset.split(","))
            except ValueError:
                raise click.BadParameter(f"needs HEIGHT_M,PITCH_DEG, got {mount_offset!r}",
                                         param_hint="--mount-offset") from None
            offset = (dh, math.radians(dp))
        from app.jobs.kinds.perception import stixel_model_for
        from inference.stixels.data import load_stixel_data
        from inference.stixels.evaluate import evaluate_model

        store = ctx.open_store(create=False)
        try:
            row, net = stixel_model_for(store, model_id)
            if threshold is not None or readout is not None:
                from dataclasses import replace

                net.config = replace(net.config, threshold=net.config.threshold if threshold is None else threshold,
                                     readout=readout or net.config.readout)
            ids = store.stixels.image_ids(source=source, split=split)
            if not ids:
                raise click.ClickException(f"no images in split '{split}' have stixel labels from '{source}'")
            if offset is not None and net.config.depth_input != "floor_ratio":
                raise click.BadParameter(f"model {row['id']} does not read the mount (depth_input "
                                         f"{net.config.depth_input!r})", param_hint="--mount-offset")
            m = evaluate_model(net, load_stixel_data(store, ids, net.config, source, mount_offset=offset))
        finally:
            store.close()
        if offset is not None:
            m["mount_offset"] = [offset[0], math.degrees(offset[1])]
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

    experiment = shared_group(cli, "experiment", EXPERIMENT_HELP)

    @experiment.command("stixels")
    @click.option("--images", type=int, default=EXPERIMENT["images"], show_default=True,
                  help="Synthetic frames to generate (80/10/10 train/val/test).")
    @click.option("--seed", type=int, default=0, show_default=True,
                  help="Seed for the synthetic frames and training.")
    @click.option("--iterations", type=int, default=EXPERIMENT["iterations"], show_default=True,
                  help="StixelNet training iterations.")
    @click.option("--lr", type=float, default=EXPERIMENT["lr"], show_default=True,
                  help="Adam learning rate (divided by 10 after 70% of the iterations).")
    @click.option("--threads", type=int, default=0, help="torch threads (0 = default).")
    @click.option("--free-weight", type=float, default=EXPERIMENT["free_weight"], show_default=True,
                  help="Optional floor-only term (0 = the PL-loss alone, as Macias-Garcia et al.).")
    @click.option("--filters", default=EXPERIMENT["filters"], show_default=True, help="Filters of the two conv layers.")
    @click.option("--fc", default=EXPERIMENT["fc"], show_default=True, help="Widths of the two hidden FC layers.")
    @click.option("--readout", type=click.Choice(["bin", "pl"]), default=EXPERIMENT["readout"], show_default=True,
                  help="Row readout of the table: best bin (issue's formula) or PL sub-bin row.")
    @click.option("--context-cols", type=int, default=EXPERIMENT["context_cols"], show_default=True,
                  help="Full-resolution columns of context each side of a stripe's input window.")
    @click.option("--threshold", type=float, default=None,
                  help="Fixed free threshold (default: chosen on the val split).")
    @click.option("--bottom-weight", type=float, default=EXPERIMENT["bottom_weight"], show_default=True,
                  help="Sampling weight of stripes whose obstacle covers the image bottom (1 = like the rest).")
    @click.option("--batch-size", type=int, default=EXPERIMENT["batch_size"], show_default=True,
                  help="Stripes per iteration (with --frame-encoder stripes: batch-size // 32 whole frames).")
    @click.option("--frame-context", type=int, default=EXPERIMENT["frame_context"], show_default=True,
                  help="Width of the frame context vector every stripe also sees (0 = off).")
    @click.option("--frame-encoder", type=click.Choice(["band", "stripes"]), default=EXPERIMENT["frame_encoder"],
                  show_default=True,
                  help="Frame context from a small conv over the whole band (band), or from the stripes' own "
                       "conv maps (stripes: training batches are whole frames, one band shift per frame).")
    @click.option("--depth-input", type=click.Choice(DEPTH_CHOICES), default=EXPERIMENT["depth_input"],
                  show_default=True,
                  help="Extra input channel from each frame's depth image: floor_ratio (measured depth over "
                       "the floor plane's depth at the pixel, from the camera mount), depth (metres / 8) or "
                       "none (the RGB model).")
    @click.option("--mount-jitter", default=EXPERIMENT["mount_jitter"], show_default=True,
                  help="HEIGHT_M,PITCH_DEG: with --depth-input floor_ratio, train on mounts off by up to this "
                       "(one uniform draw per training image; val and test keep the recorded mount; 0,0 = off).")
    @pass_ctx
    def experiment_stixels(ctx: CliContext, images: int, seed: int, iterations: int, lr: float, threads: int,
                           free_weight: float, filters: str, fc: str, readout: str, context_cols: int,
                           threshold: float | None, bottom_weight: float, frame_context: int,
                           frame_encoder: str, batch_size: int, depth_input: str, mount_jitter: str | None) -> None:
        """Reference: synthetic frames (sim ground-truth stixels) -> train -> test-split table."""
        if bottom_weight <= 0:
            raise click.BadParameter(f"--bottom-weight must be > 0, got {bottom_weight:g}")
        # only a non-default weight enters the params: they name the work folder, and the
        # default's folder (and its resumable last.pt) must stay the one it always was
        extra = {} if bottom_weight == 1.0 else {"bottom_weight": bottom_weight}
        if batch_size != EXPERIMENT["batch_size"]:
            if batch_size < 1:
                raise click.BadParameter(f"--batch-size must be >= 1, got {batch_size}")
            extra["batch_size"] = batch_size
        stixels_experiment(ctx, images, seed, iterations, threads, free_weight, lr=lr,
                           sizes={**_size_params(filters, None, fc), **_context_param(context_cols), **extra,
                                  **_frame_param(frame_context, frame_encoder), **_depth_param(depth_input),
                                  **(_jitter_param(mount_jitter) if depth_input == "floor_ratio" else {})},
                           readout=readout, threshold=threshold)


# ---------------------------------------------------------------------------------- experiments




def stixels_experiment(ctx: CliContext, images: int, seed: int, iterations: int, threads: int,
                       free_weight: float = 0.0, *, lr: float | None = None, sizes: dict | None = None,
                       readout: str = "bin", threshold: float | None = None) -> dict:
    """Generate (or reuse) sim frames, train StixelNet on train/val (free threshold chosen on
    val unless given), evaluate on test; the table uses `readout`, the other readout's summary
    is printed beside it."""
    from dataclasses import replace

    from app.jobs.kinds.perception import checkpoint_path, run_stixel_training, stixel_model_for
    from inference.safe_load import safe_load
    from inference.stixels.data import load_stixel_data
    from inference.stixels.evaluate import evaluate_model

    sizes = sizes or {}
    params = {"iterations": iterations, "threads": threads, "seed": seed, "free_weight": free_weight,
              "name": "stixelnet-experiment", "readout": readout, **sizes}
    if lr is not None:
        params["lr"] = lr
    if threshold is None:
        params["tune_threshold"] = True
    else:
        params["threshold"] = threshold
    store = ctx.open_store()
    try:
        have = ensure_synthetic(store, images, seed)
        if have != images:
            # ensure_synthetic reuses whatever synthetic frames the store holds: say so, since a
            # table over 2000 frames read as one over --images 6000 would mislead
            click.echo(f"warning: the store holds {have} synthetic frames, not the {images} asked for; "
                       "the experiment uses those (a new --db generates the size asked for)", err=True)
        # one folder per setting: resuming a last.pt of other sizes would fail
        key = "_".join(f"{k}={params[k]}" for k in sorted(params) if k not in ("name", "threads"))
        key = "".join(c if c.isalnum() or c in "=._-" else "-" for c in key)
        wd = Path(store.media_dir) / f"experiment_stixels_{key}"
        with fraction_bar("training StixelNet") as (progress, log):
            res = run_stixel_training(store, params, wd, progress, log)
        row, net = stixel_model_for(store, res["model_id"])
        ck_best = safe_load(checkpoint_path(store, row), "StixelNet checkpoint")
        ids = store.stixels.image_ids(source="human", split="test")
        data = load_stixel_data(store, ids, net.config, "human")
        m = evaluate_model(net, data)
        other = "bin" if net.config.readout == "pl" else "pl"
        net.config = replace(net.config, readout=other)
        m_other = evaluate_model(net, data)
    finally:
        store.close()
    cfg = net.config
    bottom_weight = (ck_best.get("train_settings") or {}).get("bottom_weight", 1.0)
    jitter_note = f"mount jitter {params['mount_jitter']} (m, deg) in training, " if params.get("mount_jitter") else ""
    sel = {"iteration": ck_best.get("iteration"), "select": (ck_best.get("train_settings") or {}).get("select", "within")}
    click.echo(f"StixelNet model {row['id']} ({iterations} iterations, free_weight {free_weight:g}, conv {list(cfg.conv)}, "
               f"fc {list(cfg.fc)}, context {cfg.context_cols} px a side, "
               f"{f'frame context {cfg.frame_context} ({cfg.frame_encoder}), ' if cfg.frame_context else ''}"
               f"{'' if cfg.depth_input == 'none' else f'depth input {cfg.depth_input}, '}{jitter_note}"
               f"{'' if bottom_weight == 1.0 else f'bottom weight {bottom_weight:g}, '}threshold {cfg.threshold:g} chosen on "
               f"{'val' if threshold is None else 'the command line'}), checkpoint of iteration {sel.get('iteration')} "
               f"chosen on val by {sel.get('select', 'within')}, test split, {len(ids)} images")
    click.echo(f"val split (threshold and checkpoint chosen there), readout {readout}: {_summary(res)}")
    click.echo(f"readout {readout}: {_summary(m)}")
    click.echo(f"readout {other}: {_summary(m_other)}")
    click.echo("goal: >= 90% within +-4 px and MSE <= 41.5 px^2 (Macias-Garcia et al.: 85%, 41.51 px^2); MSE is over the "
               "stripes the model did not call free, 'missed' counts the rest (they also fail within)")
    click.echo(f"per zone, readout {readout}:")
    click.echo(_zone_table(m))
    out = {"model_id": row["id"], "synthetic_images": have, "test_images": len(ids), "readout": readout, "threshold": cfg.threshold,
           "context_cols": cfg.context_cols, "frame_context": cfg.frame_context,
           "frame_encoder": cfg.frame_encoder if cfg.frame_context else None,
           "depth_input": cfg.depth_input, "mount_jitter": params.get("mount_jitter"),
           "bottom_weight": bottom_weight,
           "iteration": sel.get("iteration"), "select": sel.get("select", "within"),
           **{k: v for k, v in m.items() if k != "zones"},
           f"{other}_readout": {k: m_other.get(k) for k in ("within", "mse_px2", "missed", "false_alarm")},
           "val": {k: res.get(k) for k in ("within", "mse_px2", "missed", "false_alarm", "n")}}
    click.echo(json.dumps(out))
    return out
