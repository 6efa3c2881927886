"""`hazardnav pre-annotate`: the active detector's suggestions for a split (or given images),
stored as a pre-annotate run to review later, with a tqdm bar. Nothing is written as boxes.

Thin: app/pre_annotate.py does the work (the `pre-annotate` job kind calls it too); the newest
such run is what `store.images.next(order="useful")` ranks images by.
"""

from __future__ import annotations

import click

from app.cli.context import CliContext, pass_ctx
from app.cli.progress import fraction_bar
from labeling.records import SPLITS


def register(cli: click.Group) -> None:
    @cli.command("pre-annotate")
    @click.option("--split", type=click.Choice(SPLITS), default=None,
                  help="Images of this split (default: every image).")
    @click.option("--images", "image_ids", type=int, multiple=True,
                  help="Image id instead of a split (repeatable: --images 3 --images 7).")
    @click.option("--score-min", type=click.FloatRange(0.0, 1.0), default=0.3,
                  show_default=True, help="Keep suggestions scoring at least this.")
    @click.option("--model", "model_ref", default=None,
                  help="Model id or checkpoint (default: the active detector).")
    @click.option("--batch-size", type=click.IntRange(1, 1024), default=4, show_default=True,
                  help="Images per forward pass.")
    @click.option("--threads", type=click.IntRange(1, 1024), default=None,
                  help="torch threads.")
    @pass_ctx
    def pre_annotate_cmd(ctx: CliContext, split: str | None, image_ids: tuple[int, ...],
                         score_min: float, model_ref: str | None, batch_size: int,
                         threads: int | None) -> None:
        """Run the active model over images; keep its suggestions as a run for review."""
        from app.pre_annotate import pre_annotate

        store = ctx.open_store(create=False)
        try:
            model = int(model_ref) if model_ref and model_ref.isdigit() else model_ref
            with fraction_bar("pre-annotate") as (progress, _log):
                r = pre_annotate(store, model=model, split=split,
                                 image_ids=list(image_ids) or None, score_min=score_min,
                                 batch_size=batch_size, threads=threads, progress=progress)
        finally:
            store.close()
        click.echo(f"run {r['run_id']}: {r['suggestions']} suggestions on {r['images']} images"
                   f" (model {r['model_id']}); nothing written as boxes")
