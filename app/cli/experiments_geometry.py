"""`hazardnav experiment distance|distance-fit|tracking`: the geometry reference experiments.
Each rebuilds the simulator's worlds for its frames, so the ground truth is the simulated
scene itself, and prints a table plus one JSON line of figures (`distance-fit` refits the
distance estimator's learned layer scorer on such frames; `distance --held-out` / `--masks`
compares box and mask readings). The experiments themselves are
app/experiments/distance*.py and app/experiments/tracking.py; this is their command line.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import click

from app.cli.context import CliContext, pass_ctx
from app.cli.progress import fraction_bar
from app.cli.shared import EXPERIMENT_HELP, ensure_synthetic, shared_group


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
    @click.option("--oracle/--no-oracle", default=True, show_default=True,
                  help="Also score estimators told each object's own pixels (a perfect layer choice) "
                       "on the same noisy depth: the floor this sensor's noise sets, per range.")
    @click.option("--refuse-unreliable", is_flag=True, default=False,
                  help="Refuse the readings the refusal predictor expects to be more than 1 m^2 off "
                       "(DistanceSettings.refuse_unreliable; off by default).")
    @click.option("--masks", "masks", is_flag=True, default=False,
                  help="Compare box, predicted-mask and true-mask readings on this seed's frames "
                       "instead (what --held-out does per seed).")
    @click.option("--held-out", "held_out", is_flag=True, default=False,
                  help="The box-versus-mask comparison on the held-out seeds 13-22 (no fit saw them), "
                       "each in its own store beside --db (STEM-seedN.db, reused when there).")
    @click.option("--seeds", default=None,
                  help="With --held-out: these seeds instead of 13-22 (comma-separated).")
    @click.option("--model", "model", default=None, metavar="CKPT_OR_MODEL_ID",
                  help="Detector with a mask head for the mask_predicted row (a model id of the store "
                       "or a checkpoint file); without it the row is null.")
    @pass_ctx
    def experiment_distance(ctx: CliContext, images: int, seed: int, statistic: str, percentile: float,
                            oracle: bool, refuse_unreliable: bool, masks: bool, held_out: bool,
                            seeds: str | None, model: str | None) -> None:
        """Reference: distance/3D position of ground-truth boxes vs the simulator's objects."""
        settings: dict = {"statistic": statistic, "percentile": percentile}
        if refuse_unreliable:
            settings["refuse_unreliable"] = True
        if held_out or masks:
            chosen = [seed] if not held_out else (
                [int(x) for x in seeds.split(",") if x.strip()] if seeds else list(HELD_OUT_SEEDS))
            mask_experiment(ctx, images, chosen, settings, model, per_seed_store=held_out)
            return
        distance_experiment(ctx, images, seed, settings, oracle)

    @experiment.command("distance-fit")
    @click.argument("stores", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
    @click.option("--lam", type=float, default=None, help="L2 penalty of the fit (default: the shipped one's).")
    def experiment_distance_fit(stores: tuple[str, ...], lam: float | None) -> None:
        """Refit the distance estimator's layer scorer on the synthetic frames of STORES (each
        made by `hazardnav --db STORE experiment distance --seed N`) and print its weights, to
        paste as LAYER_SCORER_WEIGHTS in inference/distance/scoring.py."""
        distance_fit(list(stores), lam)

    @experiment.command("distance-refusal-fit")
    @click.argument("stores", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
    @click.option("--held-out", "held_out", multiple=True, type=click.Path(exists=True, dir_okay=False),
                  help="A store not fitted on, judged with the new weights (repeatable).")
    @click.option("--lam", type=float, default=None, help="L2 penalty of the fit (default: the shipped one's).")
    def experiment_distance_refusal_fit(stores: tuple[str, ...], held_out: tuple[str, ...],
                                        lam: float | None) -> None:
        """Refit the distance estimator's refusal predictor (DistanceSettings.refuse_unreliable)
        on the synthetic frames of STORES and print its weights, to paste as REFUSAL_WEIGHTS
        in inference/distance_refusal.py; per store (and per --held-out store) what refusing above
        refuse_sq_m2 does: readings refused, how many of them really were gross misses, MSE."""
        distance_refusal_fit(list(stores), list(held_out), lam)


def distance_experiment(ctx: CliContext, images: int, seed: int, settings: dict | None = None,
                        oracle: bool = True) -> dict:
    """Distance and 3D position of every ground-truth box vs the simulated scene (the logic is
    app.experiments.distance; this generates or reuses the frames, shows progress and prints
    the table and the JSON line)."""
    from app.experiments.distance import collect_records, summarise
    from app.jobs.kinds.perception import distance_settings_from

    dset = distance_settings_from(settings or {})
    store = ctx.open_store()
    try:
        ensure_synthetic(store, images, seed)
        n = len(store.images.ids(source="synthetic"))
        with fraction_bar(f"re-rendering {n} frames for ground truth") as (progress, _log):
            recs, n_images, skipped, mismatched = collect_records(store, dset, progress, oracle)
    finally:
        store.close()
    figures, groups, worst = summarise(recs, skipped, mismatched, settings or {})
    _print_distance_table(figures, groups, worst, n_images)
    if "oracle" in figures:
        _print_oracle_table(figures["oracle"])
    click.echo(json.dumps(figures))
    return figures


# seeds generated after every fit of the estimator (docs/experiments.md, "Reference experiments")
HELD_OUT_SEEDS: tuple[int, ...] = tuple(range(13, 23))


def mask_experiment(ctx: CliContext, images: int, seeds: list[int], settings: dict | None = None,
                    model: str | None = None, per_seed_store: bool = True) -> dict:
    """Box versus mask readings (app.experiments.distance_masks) on the synthetic frames of
    each seed: with `per_seed_store` each seed's store is STEM-seedN.db beside --db (the
    held-out protocol: `hazardnav --db dN.db experiment distance --seed N`, N = 13-22), else
    --db itself holds seed seeds[0]. Prints per seed, by occlusion and by class, then one JSON
    line (pooled over the seeds, and per seed)."""
    import time

    from app.experiments.distance_masks import (
        collect_mask_records,
        model_mask_source,
        summarise_masks,
    )
    from app.jobs.kinds.perception import distance_settings_from
    from labeling.store import Store

    dset = distance_settings_from(settings or {})
    recs_all: list[dict] = []
    per_seed: dict[str, dict] = {}
    skipped = mismatched = 0
    reason = None if model else "no --model given: the predicted row needs a detector with a mask head"
    started = time.monotonic()
    for seed in seeds:
        path = (ctx.db_path.with_name(f"{ctx.db_path.stem}-seed{seed}{ctx.db_path.suffix or '.db'}")
                if per_seed_store else ctx.db_path)
        store = Store.open(path, create=True)
        try:
            ensure_synthetic(store, images, seed)
            source = None
            if model and reason is None:
                try:
                    source = model_mask_source(store, model)
                except Exception as e:  # a model without a mask head, a bad id: the row says why
                    reason = f"--model {model}: {e}"
            with fraction_bar(f"seed {seed}: re-rendering for ground truth") as (progress, _log):
                try:
                    recs, sk, mm = collect_mask_records(store, dset, source, progress)
                except ValueError as e:  # the model gave no masks
                    reason = f"--model {model}: {e}"
                    recs, sk, mm = collect_mask_records(store, dset, None, progress)
        finally:
            store.close()
        for r in recs:
            r["seed"] = seed
        recs_all += recs
        skipped, mismatched = skipped + sk, mismatched + mm
        per_seed[str(seed)] = {k: v for k, v in summarise_masks(recs, sk, mm, reason).items()
                               if not k.startswith("by_")}
    out = summarise_masks(recs_all, skipped, mismatched, reason)
    out["seeds"], out["per_seed"] = seeds, per_seed
    out["settings"], out["seconds"] = settings or {}, round(time.monotonic() - started, 1)
    _print_mask_table(out)
    click.echo(json.dumps(out))
    return out


def _print_mask_table(out: dict) -> None:
    """Per seed, by occlusion and by class: each variant's MSE (m^2), its share within 0.1 m^2
    and its boxes without a distance."""
    from app.experiments.distance_masks import VARIANTS

    def cell(st: dict | None) -> str:
        if st is None:
            return f"{'-':>22s}"
        mse, w = st["mse_m2"], st["within_0_1_share"]
        return (f"{'n/a' if mse is None else f'{mse:.4f}':>8s} {'' if w is None else f'{100 * w:5.1f}%':>6s} "
                f"{st['no_distance']:4d}nd")

    click.echo(f"distance: box vs mask readings of ground-truth boxes, seeds {out['seeds']} "
               f"({out['boxes']} boxes; {out['skipped']} objects with nothing measurable, "
               f"{out['not_reproducible']} frames not reproducible, skipped)")
    click.echo(f"{'group':22s} {'n':>5s}  " + "  ".join(f"{v + ' MSE <0.1 nd':>22s}" for v in VARIANTS))
    rows = [(f"seed {k}", v) for k, v in out["per_seed"].items()]
    rows += [(f"occlusion {k}", v) for k, v in out["by_occlusion"].items()]
    rows += [(k, v) for k, v in out["by_class"].items()]
    rows += [(k, v) for k, v in out.get("by_range", {}).items()]
    rows.append(("all", out))
    for name, g in rows:
        n = (g.get("box") or {}).get("n", 0)
        click.echo(f"{name:22s} {n:5d}  " + "  ".join(cell(g.get(v)) for v in VARIANTS))
    if out.get("mask_predicted_reason"):
        click.echo(f"mask_predicted: {out['mask_predicted_reason']}")
    click.echo("worst true-mask readings (seed, image, class, occlusion, method, true m, error m, sq m^2, box sq m^2):")
    for r in out.get("worst_mask_true", []):
        box = "none" if r["box_sq_m2"] is None else f"{r['box_sq_m2']:.3f}"
        click.echo(f"  {r['seed']} {r['image']:5d} {r['class']:16s} {r['level']:6s} {r['method']:11s} "
                   f"{r['true_m']:6.2f} {r['err_m']:6.2f} {r['sq_m2']:8.3f} {box:>8s}")


def _collect(paths: list[str], what: str, read: Callable[..., Any]) -> list:
    """`read(store, progress)` of each store at `paths`, opened read-only, with a progress bar each."""
    from labeling.store import Store

    out = []
    for p in paths:
        store = Store.open(p, create=False)
        try:
            with fraction_bar(f"{what}, {p}") as (progress, _log):
                out.append(read(store, progress))
        finally:
            store.close()
    return out


def distance_fit(paths: list[str], lam: float | None = None) -> dict:
    """Collect every store's candidate layers with what forcing each one costs, fit the
    scorer, and print per store the squared error the rules' choice and the new weights'
    choice give on its boxes (the fit's own data: a held-out check is `experiment distance`
    on a store not in the list), then the weights and one JSON line."""
    from app.experiments.distance_fit import (
        SCORER_LAMBDA,
        fit_layer_scorer,
        scorer_cost,
        scorer_training_data,
    )
    data = _collect(paths, "forcing each candidate layer", scorer_training_data)
    w = fit_layer_scorer(data, SCORER_LAMBDA if lam is None else lam)
    per_store = []
    click.echo(f"{'store':40s} {'boxes':>6s} {'rules m2':>10s} {'scorer m2':>10s}")
    for p, d in zip(paths, data, strict=True):
        ours, rules = scorer_cost(w, d)
        per_store.append({"store": p, "boxes": len(d[0]), "rules_sq_m2": rules, "scorer_sq_m2": ours})
        click.echo(f"{p[-40:]:40s} {len(d[0]):6d} {rules:10.2f} {ours:10.2f}")
    line = "LAYER_SCORER_WEIGHTS: tuple[float, ...] = (" + ", ".join(f"{x:.4f}" for x in w) + ")"
    click.echo(line)
    out = {"stores": per_store, "weights": [round(float(x), 4) for x in w]}
    click.echo(json.dumps(out))
    return out


def distance_refusal_fit(paths: list[str], held_out: list[str] | None = None, lam: float | None = None) -> dict:
    """Collect every store's readings (refusal features and squared position error), fit the
    refusal predictor on `paths`, print per store (fitted on, then held out) what refusing
    the readings it predicts worse than the default refuse_sq_m2 does, the totals of each
    group, the weights and one JSON line."""
    import numpy as np

    from app.experiments.distance_fit import (
        REFUSAL_LAMBDA,
        fit_refusal,
        refusal_figures,
        refusal_training_data,
    )
    from inference.distance import DistanceSettings

    what = "readings and their errors"
    data, held = _collect(paths, what, refusal_training_data), _collect(list(held_out or []), what, refusal_training_data)
    w = fit_refusal(data, REFUSAL_LAMBDA if lam is None else lam)
    thr = DistanceSettings().refuse_sq_m2
    click.echo(f"refusing readings predicted worse than {thr:g} m^2 (a gross miss: really worse than that)")
    click.echo(f"{'store':40s} {'readings':>8s} {'refused':>7s} {'of them gross':>13s} {'gross left':>10s} "
               f"{'MSE m2':>8s} {'MSE kept':>8s}")
    rows: dict[str, list] = {"fitted": [], "held_out": []}
    for group, ps, ds in (("fitted", paths, data), ("held_out", list(held_out or []), held)):
        for p, d in zip(ps, ds, strict=True):
            fig = {"store": p, **refusal_figures(w, d, thr)}
            rows[group].append(fig)
            click.echo(f"{p[-40:]:40s} {fig['readings']:8d} {fig['refused']:7d} {fig['refused_gross']:13d} "
                       f"{fig['gross_left']:3d} of {fig['gross']:3d} {_m(fig['mse_m2'])}  {_m(fig['mse_kept_m2'])}")
        if ds:
            tot = refusal_figures(w, (np.concatenate([d[0] for d in ds]), np.concatenate([d[1] for d in ds])), thr)
            rows[f"{group}_total"] = tot
            prec = "n/a" if tot["precision"] is None else f"{tot['precision']:.2f}"
            click.echo(f"{group + ' total':40s} {tot['readings']:8d} {tot['refused']:7d} {tot['refused_gross']:13d} "
                       f"{tot['gross_left']:3d} of {tot['gross']:3d} {_m(tot['mse_m2'])}  {_m(tot['mse_kept_m2'])}"
                       f"  (precision {prec})")
    click.echo("REFUSAL_WEIGHTS: tuple[float, ...] = (" + ", ".join(f"{x:.4f}" for x in w) + ")")
    out = {**rows, "weights": [round(float(x), 4) for x in w]}
    click.echo(json.dumps(out))
    return out


def _print_distance_table(figures: dict, groups: dict[str, dict], worst: list[dict], n_images: int) -> None:
    """The readable part of the report: one row per group, the headline, the worst boxes."""
    nan = float("nan")

    def f(x: float | None) -> float:
        return nan if x is None else x

    click.echo(f"distance experiment: true boxes of {n_images} synthetic frames vs the re-rendered scene "
               f"(nearest visible point of each object); {figures['skipped']} objects with nothing measurable, "
               f"{figures['not_reproducible']} frames not reproducible, skipped")
    click.echo(f"{'group':18s} {'n':>5s} {'no dist':>7s} {'floor':>6s} {'mean err m':>10s} "
               f"{'median |err|':>12s} {'p95 |err|':>9s} {'pos MSE m2':>10s} {'< 0.1 m2':>8s}")
    for k, st in groups.items():
        click.echo(f"{k:18s} {st['n']:5d} {st['no_distance']:7d} {st['floor_plane']:6d} "
                   f"{f(st['mean_err_m']):10.3f} {f(st['median_abs_err_m']):12.3f} "
                   f"{f(st['p95_abs_err_m']):9.3f} {f(st['position_mse_m2']):10.4f} "
                   f"{100 * f(st['within_0_1m2']):7.1f}%")
    overall, trimmed = figures["position_mse_m2"], figures["position_mse_without_worst5pct_m2"]
    n_got = figures["boxes"] - figures["no_distance"]
    click.echo(f"overall 3D (floor-plane) position MSE, all {n_got} boxes with a distance: "
               f"{overall if overall is None else round(overall, 4)} m^2, "
               f"{figures['no_distance']} boxes without one (goal <= 0.02; Macias-Garcia et al.: 0.084 with stereo)")
    click.echo(f"  without the worst 5% ({len(worst)} boxes): {trimmed if trimmed is None else round(trimmed, 4)} m^2; "
               f"median position sq. error {f(figures['median_position_sq_m2']):.4f} m^2")
    for why, c in figures["no_distance_reasons"].items():
        click.echo(f"  no distance, {c['n']:3d} boxes ({c['within_reach']} truly within reach): {why}")
    if figures["median_abs_err_m"] is not None:
        click.echo(f"median |distance error| {figures['median_abs_err_m']:.3f} m; "
                   f"within 0.25 m: {100 * figures['within_25cm']:.1f}%; position sq. error < 0.1 m^2 "
                   f"(Macias-Garcia et al.'s correct detection: 87%): {100 * figures['within_0_1m2']:.1f}%")
    click.echo("worst boxes (image, class, occlusion, method, true m, estimated m, sq. error m^2):")
    for r in worst[:10]:
        click.echo(f"  {r['image']:5d} {r['class']:16s} {r['level']:6s} {r['method']:11s} "
                   f"{r['true_m']:6.2f} {r['est_m']:6.2f} {r['sq_m2']:8.3f}")
    click.echo("worst boxes within the depth reach (true range < 10 m):")
    for r in figures["worst_within_reach"]:
        click.echo(f"  {r['image']:5d} {r['class']:16s} {r['level']:6s} {r['method']:11s} "
                   f"{r['true_m']:6.2f} {r['est_m']:6.2f} {r['sq_m2']:8.3f}")


def _m(x: float | None) -> str:
    return "    n/a" if x is None else f"{x:7.4f}"


_ORACLE_NAMES = {
    "true_pixel": "measured depth at the truth's own pixel (sensor noise alone)",
    "object_5x5": "object's own pixels, 5x5 same-object mean, nearest (dense reader)",
    "object_grid": "object's own grid samples, the estimator's grid reader alone",
    "object_reader": "object's own grid samples, the estimator's reader (grid, then dense re-read)",
}


def _print_oracle_table(oracle: dict[str, dict[str, dict]]) -> None:
    """Perfect layer choice (the object's pixels from the re-render) on the same noisy depth,
    beside the estimator on the same boxes: the floor the sensor's noise sets, per range."""
    click.echo("oracle: a perfect layer choice (the object's own pixels, from the re-render) on the same "
               "noisy depth; MSE m^2 (boxes) vs the estimator on those boxes")
    for name, rows in oracle.items():
        click.echo(f"  {name}: {_ORACLE_NAMES.get(name, name)}")
        for label, st in rows.items():
            om, oe, em = st["oracle_mse_m2"], st["oracle_mse_on_estimated_m2"], st["estimator_mse_m2"]
            click.echo(f"    {label:20s} oracle {_m(om)} ({st['n']:3d});  on the {st['n_estimated']:3d} "
                       f"with an estimate: oracle {_m(oe)}, estimator {_m(em)}")


def tracking_experiment(frames: int, seed: int, fps: float) -> dict:
    """The tracking experiment (app.experiments.tracking) with a progress bar, its figures
    printed as a table and a JSON line."""
    from app.experiments.tracking import run_tracking

    with fraction_bar(f"robot run, {frames} frames") as (progress, _log):
        out = run_tracking(frames, seed, fps, progress)
    click.echo(f"tracking experiment: world {seed}, {out['frames']} frames at {fps} fps, "
               f"{out['detections']} detections (true boxes)")
    for key, v in out.items():
        click.echo(f"  {key:32s} {v if not isinstance(v, float) else round(v, 3)}")
    click.echo(json.dumps(out))
    return out
