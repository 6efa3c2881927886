"""The `pre-annotate` job kind: the active detector's suggestions for many images, stored as a
pre-annotate run (store.runs / store.detections) for later review; nothing becomes a box.

The queued form of `hazardnav pre-annotate`; both call app/pre_annotate.py. Params: model (id
or checkpoint; default the active detector), split (default: every image) or image_ids,
score_min (0.3: suggestions below it are dropped), batch_size, threads. Progress is the share
of images done; the result is the run's summary (run_id, images, suggestions, images_per_s).
labeling/ranking.py ranks images by the newest such run ("label what matters next").
"""

from __future__ import annotations

from app.jobs.context import JobContext, JobFailed
from app.jobs.registry import job_kind
from app.jobs.schema import Field, Schema
from labeling.records import SPLITS

PRE_ANNOTATE = Schema("pre-annotate", (
    Field("model", "ref", step=1, form=True, help="model id or checkpoint (0: the active one)"),
    Field("split", "choice", choices=SPLITS, form=True, form_value="train",
          help="images of this split (default: all)"),
    Field("score_min", "float", 0.3, min=0, max=1, step=0.01, form=True,
          help="keep suggestions scoring at least this"),
    Field("image_ids", "list", item="int", min=1, help="these images instead of a split"),
    Field("batch_size", "int", 4, min=1, max=1024),
    Field("threads", "int", min=1, max=1024, help="torch threads"),
), max_minutes=12 * 60.0)


@job_kind("pre-annotate", schema=PRE_ANNOTATE)
def pre_annotate_job(ctx: JobContext, params: dict) -> dict:
    """Run the model over the images; its suggestions become one pre-annotate run."""
    from app.pre_annotate import pre_annotate
    from inference.detection.errors import DetectorError

    ids = params.get("image_ids")
    model = params.get("model") or None  # 0 from the form: the active one
    try:
        result = pre_annotate(
            ctx.store, model=model, split=params.get("split"),
            image_ids=[int(i) for i in ids] if ids else None,
            score_min=float(params.get("score_min", 0.3)),
            batch_size=int(params.get("batch_size", 4)), threads=params.get("threads"),
            progress=ctx.progress, job_id=ctx.job_id)
    except DetectorError as e:  # bad weights, other classes: a retry will not help
        raise JobFailed(str(e)) from e
    ctx.log(f"run {result['run_id']}: {result['suggestions']} suggestions on "
            f"{result['images']} images")
    return result
