"""`hazardnav train | eval | detect`, `hazardnav model list|show|activate|export`,
`hazardnav experiment detector` (the real-photo experiments: experiments_real.py). Thin: each opens the store and calls
inference.detection.service (the code the job kinds run), with a tqdm bar for progress.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import click

from app.cli.context import CliContext, pass_ctx
from app.cli.progress import fraction_bar
from app.cli.shared import EXPERIMENT_HELP, shared_group


def _train_options(fn):
    opts = [
        click.option("--arch", type=click.Choice(["baseline", "context", "retinanet", "ssdlite",
                                                  "fcos"]), default="context", show_default=True,
                     help="Detector: Faster R-CNN (baseline), context Faster R-CNN (phases "
                          "1-3), RetinaNet, SSDlite or FCOS."),
        click.option("--backbone", type=click.Choice(["efficientnet_lite0", "resnet50",
                                                      "resnet18", "mobilenet_v3"]),
                     default="efficientnet_lite0", show_default=True,
                     help="Backbone network. efficientnet_lite0 starts from ImageNet weights "
                          "installed with pip; the others from random init unless "
                          "--backbone-weights."),
        click.option("--pretrained/--no-pretrained", default=None,
                     help="Start the backbone from ImageNet weights (default: yes for "
                          "efficientnet_lite0)."),
        click.option("--trainable-layers", "trainable_backbone_layers", type=int, default=None,
                     help="Backbone stages trained, counted from the top (default 3 of 5 when "
                          "pretrained: the stem and stride-2/4 stages stay frozen)."),
        click.option("--phases", default=None,
                     help="e.g. '1,2,3' (default: 1,2,3 for context, 1 otherwise)."),
        click.option("--epochs", type=int, default=12, show_default=True,
                     help="Per phase, when no --budget-minutes is given."),
        click.option("--lr", type=float, default=0.02, show_default=True,
                     help="SGD peak learning rate (batch 4)."),
        click.option("--batch-size", type=int, default=4, show_default=True,
                     help="Images per training step (per process)."),
        click.option("--schedule", type=click.Choice(["cosine", "step"]), default="cosine",
                     show_default=True, help="Learning-rate decay over each phase."),
        click.option("--warmup-iters", type=int, default=None,
                     help="Steps of linear lr warm-up per phase (default: the first 10%% of "
                          "each phase)."),
        click.option("--lr-steps", default=None,
                     help="--schedule step: epochs (per phase) where lr is multiplied by "
                          "--gamma, e.g. 8,11."),
        click.option("--gamma", type=float, default=0.1, show_default=True,
                     help="--schedule step: factor at each --lr-steps epoch."),
        click.option("--min-size", type=int, default=None,
                     help="Input short side (default 416 for efficientnet_lite0, 480 for "
                          "ResNets, 320 for MobileNet)."),
        click.option("--proposals", type=int, default=None, help="RPN proposals at test time."),
        click.option("--masks", is_flag=True, default=None,
                     help="Add a Mask R-CNN head (baseline and context arches): it learns from "
                          "the boxes that have masks, boxes alone train the rest."),
        click.option("--budget-minutes", type=float, default=None,
                     help="Training time: the whole schedule (phases, warm-up, decay) is "
                          "fitted into it from the measured step time."),
        click.option("--no-fit-anchors", is_flag=True,
                     help="Keep the default anchors instead of fitting sizes and aspect "
                          "ratios to the training boxes."),
        click.option("--backbone-weights", type=click.Path(exists=True, dir_okay=False),
                     default=None, help="Local ImageNet state_dict for the backbone "
                                        "(torchvision, or timm / lukemelas for efficientnet_lite0)."),
        click.option("--weights", default=None, help="Start from our checkpoint (path or model id)."),
        click.option("--nproc", type=int, default=1, show_default=True,
                     help="Training processes (torchrun + DistributedDataParallel)."),
        click.option("--name", default=None,
                     help="Model name in the store (default: ARCH-BACKBONE)."),
        click.option("--no-promote", is_flag=True, help="Never make the result active."),
        click.option("--limit", type=int, default=None, help="Use only the first N train images."),
        click.option("--threads", type=int, default=None,
                     help="torch threads (1 is fastest on a crowded CPU)."),
        click.option("--work-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                     help="Checkpoints here; rerun with the same dir to resume."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def _params(kw: dict) -> dict:
    skip = ("work_dir", "no_promote", "proposals", "lr_steps", "no_fit_anchors")
    p = {k: v for k, v in kw.items() if v is not None and k not in skip}
    p["promote"] = not kw.get("no_promote")
    p["fit_anchors"] = not kw.get("no_fit_anchors")
    if kw.get("lr_steps"):
        p["lr_steps"] = [int(x) for x in str(kw["lr_steps"]).split(",") if x.strip()]
    if kw.get("proposals"):
        p["rpn_pre_nms_top_n_test"] = p["rpn_post_nms_top_n_test"] = kw["proposals"]
    return p


def register(cli: click.Group) -> None:
    @cli.command("train")
    @_train_options
    @pass_ctx
    def train_cmd(ctx: CliContext, **kw) -> None:
        """Fine-tune a detector on the store's train split (val split picks the best epoch)."""
        from inference.detection import service

        store = ctx.open_store(create=False)
        params = _params(kw)
        work = kw["work_dir"] or Path(store.media_dir) / "train" / time.strftime("%Y%m%d-%H%M%S")
        with fraction_bar("train") as (progress, log):
            result = service.finetune(store, params, work, progress=progress, log=log)
        per_img = result.get("step_s_per_image")
        click.echo(f"model {result['model_id']}: val mAP@0.5 {result['val_map50']}"
                   f"{' (active)' if result['promoted'] else ''}  {result['iterations']} steps in"
                   f" {result.get('train_s') or 0:.0f} s"
                   + (f" ({per_img * 1000:.0f} ms per image)" if per_img else "")
                   + f"  checkpoint {result['checkpoint']}")

    @cli.command("eval")
    @click.option("--model", "model_ref", default=None, help="Model id or checkpoint (default: active).")
    @click.option("--split", default="test", show_default=True,
                  help="Store split to evaluate on (train, val or test).")
    @click.option("--score-thresh", type=float, default=0.5, show_default=True,
                  help="Minimum detection score (0-1) counted for P/R/F1/accuracy.")
    @click.option("--limit", type=int, default=None,
                  help="Evaluate only the first N images of the split.")
    @click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
    @pass_ctx
    def eval_cmd(ctx: CliContext, model_ref, split, score_thresh, limit, as_json) -> None:
        """Evaluate a detector: per-class P/R/F1/accuracy/IoU, mAP, by occlusion level."""
        from inference.detection import service
        from inference.detection.evaluate import format_table

        store = ctx.open_store(create=False)
        with fraction_bar("eval") as (progress, _log):
            m = service.evaluate(store, model_ref, split=split, score_thresh=score_thresh,
                                 limit=limit, progress=progress)
        click.echo(json.dumps(m, default=float) if as_json else format_table(m))

    @cli.command("detect")
    @click.option("--model", "model_ref", default=None, help="Model id or checkpoint (default: active).")
    @click.option("--split", default=None, help="Only this split (default: every image).")
    @click.option("--image", "image_ids", type=int, multiple=True, help="Image id (repeatable).")
    @click.option("--source", default=None, help="Only images of this source (e.g. bag).")
    @click.option("--score-thresh", type=float, default=0.5, show_default=True,
                  help="Keep detections scoring at least this (0-1).")
    @click.option("--nms-thresh", type=float, default=0.5, show_default=True,
                  help="IoU (0-1) above which overlapping boxes of a class are suppressed.")
    @click.option("--batch-size", type=int, default=4, show_default=True,
                  help="Images per forward pass.")
    @click.option("--proposals", type=int, default=None,
                  help="RPN proposals kept per image (Faster R-CNN; default: the model's).")
    @pass_ctx
    def detect_cmd(ctx: CliContext, model_ref, split, image_ids, source, score_thresh,
                   nms_thresh, batch_size, proposals) -> None:
        """Run a detector over images; detections are stored as one run."""
        from inference.detection import service

        store = ctx.open_store(create=False)
        with fraction_bar("detect") as (progress, _log):
            r = service.detect(store, model_ref, split=split, image_ids=list(image_ids) or None,
                               source=source,
                               score_thresh=score_thresh, nms_thresh=nms_thresh,
                               batch_size=batch_size, proposals=proposals, progress=progress)
        click.echo(f"run {r['run_id']}: {r['detections']} detections on {r['images']} images"
                   f" ({r['images_per_s']:.2f} images/s)")

    model = shared_group(cli, "model", "Trained models: list, show, activate, export.")

    @model.command("list")
    @click.option("--task", default=None, help="detector or stixels (default: all).")
    @pass_ctx
    def model_list(ctx: CliContext, task) -> None:
        """Models in the store; * marks the active one per task."""
        store = ctx.open_store(create=False)
        click.echo(f"{'':2}{'id':>4}  {'task':<9}{'arch':<10}{'backbone':<14}{'val mAP50':>10}"
                   f"{'test mAP50':>11}  name")
        for m in store.models.find(task):
            met = m.get("metrics") or {}

            def fmt(v):
                return f"{v:.4f}" if isinstance(v, int | float) else "-"

            click.echo(f"{'*' if m['active'] else ' ':2}{m['id']:>4}  {m['task']:<9}"
                       f"{m['arch'] or '-':<10}{m['backbone'] or '-':<14}"
                       f"{fmt(met.get('val_map50')):>10}{fmt(met.get('test_map50')):>11}"
                       f"  {m.get('name') or ''}")

    @model.command("show")
    @click.argument("model_id", type=int)
    @pass_ctx
    def model_show(ctx: CliContext, model_id: int) -> None:
        """One model's row (classes, config, metrics) as JSON."""
        store = ctx.open_store(create=False)
        row = dict(store.models.get(model_id))
        met = dict(row.get("metrics") or {})
        for ev in (met.get("eval") or {}).values():
            ev.pop("pr_curve", None)
            for occ in ev.get("by_occlusion", {}).values():
                occ.pop("pr_curve", None)
        row["metrics"] = met
        click.echo(json.dumps(row, indent=2, default=str))

    @model.command("activate")
    @click.argument("model_id", type=int)
    @pass_ctx
    def model_activate(ctx: CliContext, model_id: int) -> None:
        """Make a model the one its task uses by default."""
        store = ctx.open_store(create=False)
        store.models.activate(model_id)
        row = store.models.get(model_id)
        click.echo(f"model {model_id} is now the active {row['task']} model")

    @model.command("export")
    @click.argument("model_id", type=int)
    @click.argument("dest", type=click.Path(dir_okay=False, path_type=Path))
    @pass_ctx
    def model_export(ctx: CliContext, model_id: int, dest: Path) -> None:
        """Copy a model's checkpoint (a plain torch.save dict) to DEST."""
        from inference.detection.service import checkpoint_path

        store = ctx.open_store(create=False)
        src = checkpoint_path(store, store.models.get(model_id))
        if not src.is_file():
            raise click.ClickException(f"model {model_id}: checkpoint file {src} is missing")
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dest)
        click.echo(f"exported model {model_id} to {dest}")

    experiment = shared_group(cli, "experiment", EXPERIMENT_HELP)

    @experiment.command("detector")
    @click.option("--budget-minutes", type=float, default=30.0, show_default=True,
                  help="Training wall time per arm.")
    @click.option("--images", "n_images", type=int, default=1500, show_default=True,
                  help="Synthetic images to generate when the store has none.")
    @click.option("--seed", type=int, default=0, show_default=True,
                  help="Seed for the synthetic dataset and training.")
    @click.option("--backbone", default="efficientnet_lite0", show_default=True,
                  help="Backbone for every arm (efficientnet_lite0, resnet50, resnet18, "
                       "mobilenet_v3).")
    @click.option("--pretrained/--no-pretrained", default=None,
                  help="ImageNet weights (default: yes for efficientnet_lite0).")
    @click.option("--min-size", type=int, default=None,
                  help="Input short side in px (default: the backbone's, 416 for Lite0).")
    @click.option("--epochs", type=int, default=100, show_default=True,
                  help="Upper bound; the budget normally ends training first.")
    @click.option("--lr", type=float, default=0.02, show_default=True,
                  help="SGD peak learning rate of every arm.")
    @click.option("--eval-limit", type=int, default=None, help="Evaluate on the first N test images.")
    @click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Also write the results as JSON here.")
    @click.option("--arches", default="baseline,context", show_default=True,
                  help="Detectors to compare, e.g. baseline,context,retinanet,ssdlite,fcos.")
    @click.option("--threads", type=int, default=None, help="torch threads per run.")
    @click.option("--parallel", is_flag=True,
                  help="Train the arms at once, one process each, sharing the CPU cores "
                       "(wall time: one budget instead of one per arm).")
    @pass_ctx
    def experiment_detector(ctx: CliContext, budget_minutes, n_images, seed, backbone,
                            pretrained, min_size, epochs, lr, eval_limit, out, arches, threads,
                            parallel) -> None:
        """Baseline vs context Faster R-CNN on the synthetic benchmark, same budget, by occlusion."""
        store = ctx.open_store(create=True)
        if store.images.count() == 0:
            from maps.sim.dataset import generate_dataset

            with fraction_bar("generate") as (progress, _log):
                gen = generate_dataset(store, n_images, seed, progress=progress)
            click.echo(f"generated {n_images} synthetic images: {json.dumps(gen, default=str)[:300]}")
        arms = [a.strip() for a in arches.split(",") if a.strip()]
        from inference.detection.builders import DEFAULT_MIN_SIZE, is_pretrained

        min_size = min_size or DEFAULT_MIN_SIZE.get(backbone, 416)
        pretrained = is_pretrained(backbone, None, pretrained)
        settings = {"budget_minutes": budget_minutes, "seed": seed, "backbone": backbone,
                    "pretrained": pretrained, "min_size": min_size, "epochs": epochs, "lr": lr,
                    "eval_limit": eval_limit}
        if parallel and len(arms) > 1:
            import os

            per = threads or max(1, (os.cpu_count() or 2) // len(arms))
            rows = _parallel_arms(ctx.db_path, arms, settings, per,
                                  Path(store.media_dir) / "experiment")
        else:
            rows = {arch: _experiment_arm(store, arch, settings, threads) for arch in arms}
        click.echo(_experiment_table(rows, budget_minutes, backbone, min_size, pretrained))
        if out:
            out.write_text(json.dumps(rows, default=float, indent=1))


# Settings of the reference experiment for the torchvision backbones that are not their
# fine-tuning defaults, and why: on a CPU, RoIAlign's backward pass and the proposal count
# dominate a training step, so fewer sampled RoIs and proposals (and one RoIAlign sample per bin
# side) made a training step ~1.5x faster in one measurement here. Lite0's own defaults
# (300 proposals, 128 RoIs) are its recipe.
EXPERIMENT_RECIPE = {
    "box_batch_size_per_image": 64, "roi_sampling_ratio": 1,
    "rpn_pre_nms_top_n_train": 1000, "rpn_post_nms_top_n_train": 600,
}


def _experiment_arm(store, arch: str, settings: dict, threads: int | None) -> dict:
    """Train one arm for the budget and evaluate it on the test split."""
    from inference.detection import service

    epochs = settings["epochs"]
    key = (f"{arch}-{settings['backbone']}{'' if settings['pretrained'] else '-random'}-"
           f"{settings['min_size']}px-"
           f"{settings['budget_minutes']:g}min-{epochs}ep-lr{settings['lr']:g}-seed{settings['seed']}")
    # Same command, same folder: an interrupted experiment resumes (a finished arm is
    # reused); any other setting trains afresh.
    work = Path(store.media_dir) / "experiment" / key
    params = {
        **({} if settings["backbone"] == "efficientnet_lite0" else EXPERIMENT_RECIPE),
        "arch": arch, "backbone": settings["backbone"], "pretrained": settings["pretrained"],
        "min_size": settings["min_size"],
        "epochs": epochs, "lr": settings["lr"], "budget_minutes": settings["budget_minutes"],
        "seed": settings["seed"], "promote": False, "name": f"experiment-{arch}",
        "eval_every": 1,
        # Same budget for both arms; the context arm spends it over its three phases with the
        # training default split (70/10/20 %), most of it on phase 1 (the whole detector).
        "phases": [1, 2, 3] if arch == "context" else [1], "threads": threads,
    }
    with fraction_bar(f"train {arch}") as (progress, log):
        res = service.finetune(store, params, work, progress=progress, log=log)
    with fraction_bar(f"eval {arch}") as (progress, _log):
        m = service.evaluate(store, res["model_id"], split="test", limit=settings["eval_limit"],
                             progress=progress, threads=threads)
    return {"model_id": res["model_id"], "val_map50": res["val_map50"],
            "iterations": res["iterations"], "metrics": m}


def _parallel_arms(db: Path, arms: list[str], settings: dict, threads: int, folder: Path) -> dict:
    """One `experiment detector --arches ARM` process per arm, all at once; their JSON merged.
    Each child's output goes to a log file beside its result, and the bar shows elapsed time
    against the budget."""
    import subprocess
    import sys

    from inference.environment import child_env

    folder.mkdir(parents=True, exist_ok=True)
    procs = {}
    for arch in arms:
        args = [sys.executable, "-m", "app.cli.main", "--db", str(db), "experiment", "detector",
                "--arches", arch, "--threads", str(threads), "--out", str(folder / f"{arch}.json"),
                "--budget-minutes", str(settings["budget_minutes"]), "--seed", str(settings["seed"]),
                "--backbone", settings["backbone"], "--min-size", str(settings["min_size"]),
                "--epochs", str(settings["epochs"]), "--lr", str(settings["lr"]),
                "--pretrained" if settings["pretrained"] else "--no-pretrained"]
        if settings["eval_limit"]:
            args += ["--eval-limit", str(settings["eval_limit"])]
        logf = open(folder / f"{arch}.log", "w")  # noqa: SIM115 - closed below
        procs[arch] = (subprocess.Popen(args, stdout=logf, stderr=subprocess.STDOUT,
                                        env=child_env()), logf)
    budget = 60.0 * settings["budget_minutes"]
    start = time.monotonic()
    try:
        with fraction_bar(f"train {'+'.join(arms)} in parallel") as (progress, _log):
            while any(p.poll() is None for p, _ in procs.values()):
                left = [a for a, (p, _) in procs.items() if p.poll() is None]
                progress((time.monotonic() - start) / (budget * 1.1), f"running: {', '.join(left)}")
                time.sleep(2.0)
    finally:
        for p, logf in procs.values():
            if p.poll() is None:
                p.terminate()
            logf.close()
    rows = {}
    for arch, (p, _) in procs.items():
        if p.returncode != 0:
            raise click.ClickException(f"arm {arch} failed (exit {p.returncode}); see {folder / (arch + '.log')}")
        rows.update(json.loads((folder / f"{arch}.json").read_text()))
    return rows


def _experiment_table(rows: dict, budget: float, backbone: str, size: int,
                      pretrained: bool = False) -> str:
    def f(v):
        return "-" if v is None else f"{v:.3f}"

    init = "ImageNet" if pretrained else "random init"
    lines = [f"reference experiment: {backbone} ({init}) {size}px, {budget:g} min training per arm",
             f"{'arch':<10}{'mAP50':>7}{'mAP':>7}{'P':>7}{'R':>7}{'F1':>7}{'Acc':>7}{'img/s':>7}"
             f"{'low':>8}{'medium':>8}{'high':>8}  (mAP@0.5 by occlusion)"]
    for arch, r in rows.items():
        m = r["metrics"]
        occ = m.get("by_occlusion", {})
        lines.append(
            f"{arch:<10}{f(m['map50']):>7}{f(m['map']):>7}{f(m['precision']):>7}"
            f"{f(m['recall']):>7}{f(m['f1']):>7}{f(m['accuracy']):>7}{m['images_per_s']:>7.2f}"
            + "".join(f"{f(occ.get(lv, {}).get('map50')):>8}" for lv in ("low", "medium", "high"))
        )
    return "\n".join(lines)
