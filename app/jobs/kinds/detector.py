"""Detector job kinds: `finetune`, `evaluate`, `detect`.

Thin wrappers around inference.detection.service, which the CLI calls too. `finetune` trains
in ``ctx.work_dir`` (kept across retries), so a killed or re-queued job resumes from its last
checkpoint with the same optimizer state; loss lines and val metrics stream to the job log and
progress message; the result holds the final metrics and the registered model id.

Params (each kind's schema, app/jobs/detector_params.py, lists them with their ranges):
- finetune: arch, backbone, phases ([1, 2, 3] for context), epochs, lr, momentum,
  weight_decay, batch_size, warmup_iters, lr_steps, gamma, min_size, budget_minutes,
  backbone_weights (local path), weights (our checkpoint path or model id), nproc (torchrun
  ranks), promote (default true: activate if val mAP@0.5 beats the active model's), name,
  train_split, val_split, limit, threads, masks (a Mask R-CNN head on baseline/context), plus
  build settings (rpn_post_nms_top_n_test, ...).
- evaluate: model (id or checkpoint path; default the active one), split ("test"),
  score_thresh (0.5), limit; a model with a mask head also reports mask AP.
- detect: model, split / source ("bag": a bag's frames) or image_ids, score_thresh (0.5), nms_thresh (0.5), batch_size,
  proposals.
"""

from __future__ import annotations

from app.jobs.context import JobContext, JobFailed
from app.jobs.detector_params import DETECT, EVALUATE, FINETUNE
from app.jobs.registry import job_kind
from inference.detection import service
from inference.detection.errors import BadWeights, ClassMismatch, DetectorError


def _permanent(fn):
    """Bad params / files will not get better on retry: fail the job for good."""

    def wrapper(ctx: JobContext, params: dict) -> dict:
        try:
            return fn(ctx, params)
        except (ClassMismatch, BadWeights) as e:
            raise JobFailed(str(e)) from e
        except DetectorError as e:
            raise JobFailed(str(e)) from e

    wrapper.__name__ = fn.__name__
    wrapper.__doc__ = fn.__doc__
    return wrapper


@job_kind("finetune", schema=FINETUNE)
@_permanent
def finetune_job(ctx: JobContext, params: dict) -> dict:
    """Fine-tune a detector on the store's train split, validate on val, register it."""
    if ctx.attempt > 1:
        ctx.log(f"attempt {ctx.attempt}: resuming from {ctx.work_dir / 'last.pt'} if present")
    return service.finetune(ctx.store, params, ctx.work_dir, progress=ctx.progress,
                            log=ctx.log, job_id=ctx.job_id)


@job_kind("evaluate", schema=EVALUATE)
@_permanent
def evaluate_job(ctx: JobContext, params: dict) -> dict:
    """Evaluate a detector on a split; metrics go to the model row and an evaluate run."""
    m = service.evaluate(
        ctx.store, params.get("model"), split=params.get("split", "test"),
        score_thresh=float(params.get("score_thresh", 0.5)), limit=params.get("limit"),
        progress=ctx.progress, job_id=ctx.job_id, threads=params.get("threads"),
    )
    ctx.log(f"mAP@0.5 {m['map50']} mAP@[.5:.95] {m['map']} recall {m['recall']:.3f}"
            f" precision {m['precision']:.3f} images/s {m['images_per_s']:.2f}")
    if "mask_map50" in m:
        ctx.log(f"mask mAP@0.5 {m['mask_map50']} mask mAP@[.5:.95] {m['mask_map']}")
    return m


@job_kind("detect", schema=DETECT)
@_permanent
def detect_job(ctx: JobContext, params: dict) -> dict:
    """Run a detector over images and store the detections as one run."""
    ids = params.get("image_ids")
    return service.detect(
        ctx.store, params.get("model"), split=params.get("split"),
        image_ids=[int(i) for i in ids] if ids else None, source=params.get("source"),
        score_thresh=float(params.get("score_thresh", 0.5)),
        nms_thresh=float(params.get("nms_thresh", 0.5)),
        batch_size=int(params.get("batch_size", 4)), proposals=params.get("proposals"),
        progress=ctx.progress, job_id=ctx.job_id, threads=params.get("threads"),
    )
