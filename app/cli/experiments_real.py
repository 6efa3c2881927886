"""`hazardnav experiment real-detector | label-order`: the experiments on real photos (by default
the stairs photos in ../shared/realdata). Each scripts what a user types (a fresh store,
`import voc`, `train --budget-minutes`, `eval`) through the CLI itself, so its figures are the
ones a new user reaches; the bodies are app/experiments/real_detector.py and label_order.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from app.cli.context import CliContext, pass_ctx
from app.cli.shared import EXPERIMENT_HELP, shared_group


def register(cli: click.Group) -> None:
    experiment = shared_group(cli, "experiment", EXPERIMENT_HELP)

    @experiment.command("real-detector")
    @click.option("--data", "data_dir", type=click.Path(exists=True, file_okay=False,
                                                        path_type=Path),
                  default=None, help="VOC folder with train/ valid/ test/ (default: the stairs "
                                     "photos in the shared realdata: $HAZARDNAV_SHARED or "
                                     "../shared beside a checkout).")
    @click.option("--budget-minutes", type=float, default=15.0, show_default=True,
                  help="train --budget-minutes of every arm.")
    @click.option("--arms", default="pretrained,random", show_default=True,
                  help="pretrained (the CLI default) and/or random (--no-pretrained).")
    @click.option("--map", "class_map", multiple=True, default=("Stairs=staircase",),
                  show_default=True, help="import voc --map entries.")
    @click.option("--train-arg", "train_args", multiple=True,
                  help="Extra `train` option for every arm (repeatable), e.g. --train-arg=--lr=0.01.")
    @click.option("--masks", is_flag=True,
                  help="Train a mask head on the photos' polygons (train --masks) and report "
                       "mask AP beside box AP.")
    @click.option("--score-model", "score", multiple=True,
                  type=click.Path(exists=True, dir_okay=False, path_type=Path),
                  help="Also score this checkpoint on the test split, without training "
                       "(e.g. the synthetic benchmark's model: the domain gap).")
    @click.option("--work", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Folder for the arms' stores (default: <db stem>_real/ beside --db).")
    @click.option("--threads", type=int, default=None, help="torch threads.")
    @click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Also write the results as JSON here.")
    @pass_ctx
    def experiment_real_detector(ctx: CliContext, data_dir, budget_minutes, arms, class_map,
                                 train_args, masks, score, work, threads, out) -> None:
        """Real photos, plain CLI: fresh store, import, train with a budget, test mAP, for a
        pretrained and a random-init backbone side by side."""
        from app.experiments.real_detector import format_table, run_real_detector, summary_line

        data_dir = data_dir or _stairs_photos()
        work = work or Path(ctx.db_path).with_name(Path(ctx.db_path).stem + "_real")
        result = run_real_detector(
            work, data_dir, budget_minutes=budget_minutes,
            arms=[a.strip() for a in arms.split(",") if a.strip()], class_map=class_map,
            extra_args=[*train_args, *(["--masks"] if masks else [])], threads=threads,
            score=list(score), echo=click.echo)
        if out:
            out.write_text(json.dumps(result, indent=1))
        click.echo(format_table(result))
        click.echo(summary_line(result))

    @experiment.command("label-order")
    @click.option("--data", "data_dir", type=click.Path(exists=True, file_okay=False,
                                                        path_type=Path),
                  default=None, help="VOC folder with train/ valid/ test/ (default: the stairs "
                                     "photos in the shared realdata).")
    @click.option("--sizes", default="50,100,200", show_default=True,
                  help="Labelled training images at each point (the first is the seed).")
    @click.option("--budget-minutes", type=float, default=3.0, show_default=True,
                  help="train --budget-minutes of every point.")
    @click.option("--map", "class_map", multiple=True, default=("Stairs=staircase",),
                  show_default=True, help="import voc --map entries.")
    @click.option("--train-arg", "train_args", multiple=True,
                  help="Extra `train` option for every point (repeatable).")
    @click.option("--work", type=click.Path(file_okay=False, path_type=Path), default=None,
                  help="Folder for the points' stores (default: <db stem>_order/ beside --db).")
    @click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path),
                  default=None, help="Also draw test mAP against labelled images (PNG).")
    @click.option("--threads", type=int, default=None, help="torch threads.")
    @click.option("--out", type=click.Path(dir_okay=False, path_type=Path), default=None,
                  help="Also write the results as JSON here.")
    @pass_ctx
    def experiment_label_order(ctx: CliContext, data_dir, sizes, budget_minutes, class_map,
                               train_args, work, plot_path, threads, out) -> None:
        """Label N images in file order or most-useful-first (Annotate's Next), fine-tune
        the same budget, compare test mAP: does the ranking pay?"""
        from app.experiments.label_order import (
            format_table,
            plot,
            run_label_order,
            summary_line,
        )

        try:
            counts = [int(x) for x in sizes.split(",") if x.strip()]
        except ValueError:
            raise click.BadParameter(f"'{sizes}': expected image counts like 50,100,200",
                                     param_hint="--sizes") from None
        data_dir = data_dir or _stairs_photos()
        work = work or Path(ctx.db_path).with_name(Path(ctx.db_path).stem + "_order")
        result = run_label_order(work, data_dir, sizes=counts, budget_minutes=budget_minutes,
                                 class_map=class_map, extra_args=list(train_args),
                                 threads=threads, echo=click.echo)
        if out:
            out.write_text(json.dumps(result, indent=1))
        if plot_path:
            click.echo(f"plot: {plot(result, plot_path)}")
        click.echo(format_table(result))
        click.echo(summary_line(result))


def _stairs_photos() -> Path:
    """The default real data of the experiments: the stairs photos in the shared realdata."""
    from inference.environment import SHARED_ENV, realdata_dir

    realdata = realdata_dir()
    if realdata is None:
        raise click.ClickException(f"no shared data folder (set {SHARED_ENV}); pass"
                                   " --data VOC_FOLDER")
    data_dir = realdata / "hazards" / "laas_stairs_roboflow_voc"
    if not data_dir.is_dir():
        raise click.ClickException(f"{data_dir}: not found; pass --data VOC_FOLDER")
    return data_dir
