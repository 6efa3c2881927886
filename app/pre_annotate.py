"""Pre-annotation: run the active detector over many images and keep its outputs as
suggestions to review later, never as boxes.

The suggestions are one run of the model (`store.runs` row of kind "pre-annotate", name
"pre-annotate") with its rows in `store.detections`; labeling/ranking.py ranks images by them
("label what matters next") and a person turns a suggestion into a box by accepting it. The
`pre-annotate` job kind (app/jobs/kinds/pre_annotate.py) and `hazardnav pre-annotate`
(app/cli/pre_annotate.py) both call `pre_annotate`, with the job's progress or a tqdm bar.
The model is loaded read-only through inference.detection.service.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from labeling.errors import HazardnavError

KIND = "pre-annotate"
SCORE_MIN = 0.3  # low: an unsure suggestion is what ranking wants to see

ProgressFn = Callable[[float, str], None]


class PreAnnotateError(HazardnavError):
    """Nothing to run on, or no model to run."""


def pre_annotate(
    store: Any, *, model: int | str | None = None, split: str | None = None,
    image_ids: Sequence[int] | None = None, score_min: float = SCORE_MIN,
    batch_size: int = 4, threads: int | None = None, progress: ProgressFn | None = None,
    job_id: int | None = None,
) -> dict:
    """Suggestions of `model` (default: the active detector) for the images given (ids, else
    the split, else every image), kept with score >= `score_min`, as one pre-annotate run.
    Returns {run_id, model_id, images, suggestions, images_per_s}. An interrupted run is
    marked failed, so ranking never reads half of one."""
    import torch

    from inference.detection import service
    from inference.detection.builders import set_inference_options
    from inference.detection.data import to_tensor

    if not 0.0 <= score_min <= 1.0:
        raise PreAnnotateError(f"score_min must be in [0, 1], got {score_min}")
    if model is None and store.models.active("detector") is None:
        raise PreAnnotateError("no active detector: train one (hazardnav train) or activate "
                               "one (hazardnav model activate ID)")
    report = progress or (lambda _f, _m: None)
    if threads:
        torch.set_num_threads(int(threads))
    row, _path = service.resolve_model(store, model)
    net, classes = service.load_model(store, model)
    set_inference_options(net, score_thresh=score_min)
    ids = list(image_ids) if image_ids else list(store.images.ids(split=split))
    if not ids:
        raise PreAnnotateError(f"no images to pre-annotate (split={split!r})")
    run_id = store.runs.add(row["id"] if row else None, KIND, name=KIND, job_id=job_id,
                            params={"split": split, "images": len(ids), "score_min": score_min,
                                    "image_ids": list(ids) if image_ids else None})
    total = 0
    started = time.perf_counter()
    report(0.0, f"pre-annotating {len(ids)} images")
    try:
        for k in range(0, len(ids), batch_size):
            chunk = ids[k:k + batch_size]
            images = [to_tensor(store.images.load_rgb(i)) for i in chunk]
            with torch.inference_mode():
                outs = net(images)
            for image_id, out in zip(chunk, outs, strict=True):
                dets = [
                    {"class_name": classes[int(lab) - 1], "x1": float(b[0]), "y1": float(b[1]),
                     "x2": float(b[2]), "y2": float(b[3]), "score": float(s)}
                    for b, lab, s in zip(out["boxes"], out["labels"], out["scores"], strict=True)
                    if float(s) >= score_min and 1 <= int(lab) <= len(classes)
                ]
                total += store.detections.add(run_id, image_id, dets)
            done = min(k + batch_size, len(ids))
            report(done / len(ids), f"pre-annotated {done}/{len(ids)} images, {total} suggestions")
    except BaseException:
        store.runs.finish(run_id, {"suggestions": total, "interrupted": True}, state="failed")
        raise
    seconds = time.perf_counter() - started
    summary = {"run_id": run_id, "model_id": row["id"] if row else None, "images": len(ids),
               "suggestions": total,
               "images_per_s": round(len(ids) / seconds, 3) if seconds > 0 else None}
    store.runs.finish(run_id, summary)
    return summary
