"""Store-facing detector work shared by the CLI and the job kinds: fine-tune, evaluate, detect.

Both front ends stay thin: they turn options into params and pass progress/log callbacks
(tqdm for the CLI, the job row for jobs). Models are rows in the store's models table with the
checkpoint under ``<media>/models/``; evaluation results are stored with the model (``metrics``)
and as an ``evaluate`` run (with mask AP beside box AP when the model has a mask head);
detections as a ``detect`` run's rows (each with its RLE ``mask`` from a mask head).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from inference.detection.builders import ARCHS, BACKBONES, DEFAULT_BACKBONE, DEFAULT_MIN_SIZE
from inference.detection.checkpoint import (
    check_classes,
    load_detector,
    non_finite_tensors,
    plain,
    read_checkpoint,
)
from inference.detection.data import StoreDetections, store_class_names, to_tensor
from inference.detection.errors import DetectorError
from inference.detection.evaluate import evaluate_model
from inference.detection.launch import run_spec
from inference.detection.mask_head import has_mask_head, rle_masks
from inference.environment import child_env

ProgressFn = Callable[[float, str], None]
LogFn = Callable[[str], None]
TASK = "detector"
TRAIN_KEYS = ("phases", "epochs", "lr", "momentum", "weight_decay", "batch_size", "schedule",
              "warmup_iters", "warmup_frac", "warmup_factor", "final_lr_factor", "lr_steps",
              "gamma", "grad_clip", "max_iters_per_epoch", "val_points", "val_score_thresh",
              "eval_every", "seed", "log_every")
BUILD_KEYS = ("min_size", "max_size", "trainable_backbone_layers", "pretrained", "anchor_sizes",
              "anchor_ratios", "box_detections_per_img",
              "box_score_thresh", "box_nms_thresh", "rpn_pre_nms_top_n_test",
              "rpn_post_nms_top_n_test", "rpn_pre_nms_top_n_train", "rpn_post_nms_top_n_train",
              "rpn_batch_size_per_image", "box_batch_size_per_image", "representation_size",
              "roi_sampling_ratio", "context_level", "context_dilations", "fast", "masks")


def _quiet(_a: Any = None, _b: Any = None) -> None:
    return None


def models_dir(store: Any) -> Path:
    d = Path(store.media_dir) / "models"
    d.mkdir(parents=True, exist_ok=True)
    return d


def checkpoint_path(store: Any, model: dict) -> Path:
    """A model row's checkpoint file (absolute, or relative to the media folder)."""
    if not model.get("checkpoint"):
        raise DetectorError(f"model {model['id']} has no checkpoint file")
    p = Path(model["checkpoint"])
    return p if p.is_absolute() else Path(store.media_dir) / p


def resolve_model(store: Any, ref: int | str | None) -> tuple[dict | None, Path]:
    """None: the active detector; an int (or digits): a model id; else a checkpoint path."""
    if ref is None:
        model = store.models.active(TASK)
        if model is None:
            raise DetectorError("no active detector model: train one or `hazardnav model activate ID`")
        return model, checkpoint_path(store, model)
    if isinstance(ref, int) or str(ref).isdigit():
        model = store.models.get(int(ref))
        if model["task"] != TASK:
            raise DetectorError(f"model {ref} is a {model['task']} model, not a detector")
        return model, checkpoint_path(store, model)
    path = Path(str(ref))
    if not path.is_file():
        raise DetectorError(f"{path}: no such checkpoint file (and not a model id)")
    return None, path


def _pick(params: dict, keys: Sequence[str]) -> dict:
    return {k: params[k] for k in keys if params.get(k) is not None}


def training_spec(store: Any, params: dict, work_dir: Path) -> dict:
    """Turn fine-tune params into a launch spec (what every rank runs)."""
    arch = params.get("arch", "context")
    backbone = params.get("backbone") or DEFAULT_BACKBONE
    if arch not in ARCHS:
        raise DetectorError(f"unknown arch '{arch}'; choose one of {', '.join(ARCHS)}")
    if backbone not in BACKBONES:
        raise DetectorError(f"unknown backbone '{backbone}'; choose one of {', '.join(BACKBONES)}")
    classes = store_class_names(store)
    if not classes:
        raise DetectorError("the store has no classes: add the taxonomy first")
    if store.path is None:
        raise DetectorError("training needs a store on disk (an in-memory store cannot be shared)")
    phases = params.get("phases") or ((1, 2, 3) if arch == "context" else (1,))
    if isinstance(phases, str):
        phases = [int(p) for p in phases.replace(",", " ").split()]
    build = {"arch": arch, "backbone": backbone, "num_classes": len(classes) + 1,
             "min_size": params.get("min_size") or DEFAULT_MIN_SIZE[backbone],
             **_pick(params, BUILD_KEYS)}
    train = {"phases": list(phases), **_pick(params, TRAIN_KEYS)}
    if params.get("budget_minutes") is not None:
        train["time_budget_s"] = float(params["budget_minutes"]) * 60.0
        if params.get("budget_split"):
            train["phase_budget"] = [float(x) for x in params["budget_split"]]
    parent = params.get("parent_id")
    weights = params.get("weights")
    if weights is not None and (isinstance(weights, int) or str(weights).isdigit()):
        parent = int(weights)
        _, weights = resolve_model(store, int(weights))
    return {
        "build": build, "train": train, "classes": classes, "work_dir": str(work_dir),
        "seed": int(params.get("seed", 0)), "threads": params.get("threads"),
        "fit_anchors": bool(params.get("fit_anchors", True)),
        "backbone_weights": str(params["backbone_weights"]) if params.get("backbone_weights")
        else None,
        "weights": str(weights) if weights else None, "parent_id": parent,
        "data": {"kind": "store", "db": str(store.path),
                 "train_split": params.get("train_split", "train"),
                 "val_split": params.get("val_split", "val"),
                 "augment": bool(params.get("augment", True)), "limit": params.get("limit"),
                 "val_limit": params.get("val_limit")},
    }


def _run_torchrun(spec: dict, nproc: int, progress: ProgressFn, log: LogFn) -> dict:
    """Run the spec under torchrun, relaying rank output to log/progress; kill on cancel."""
    work = Path(spec["work_dir"])
    spec_path = work / "spec.json"
    spec_path.write_text(json.dumps(spec))
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [str(torchrun) if torchrun.exists() else "torchrun", "--standalone",
           "--nproc-per-node", str(nproc), "-m", "inference.detection.launch", str(spec_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=child_env(), start_new_session=True)
    tail: list[str] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            line = line.rstrip("\n")
            if line.startswith("PROGRESS "):
                _, frac, *msg = line.split(" ", 2)
                progress(float(frac), msg[0] if msg else "")
            else:
                tail = (tail + [line])[-30:]
                log(line)
        rc = proc.wait()
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    if rc != 0:
        # Not a DetectorError: a crashed rank may be transient, so a job retries (and resumes).
        raise RuntimeError(f"torchrun exited with {rc}:\n" + "\n".join(tail[-10:]))
    return json.loads((work / "result.json").read_text())


def finetune(
    store: Any, params: dict, work_dir: Path, *, progress: ProgressFn | None = None,
    log: LogFn | None = None, job_id: int | None = None,
) -> dict:
    """Train, register the best checkpoint as a model row, promote it if asked and better."""
    progress = progress or _quiet
    log = log or _quiet
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    spec = training_spec(store, params, work_dir)
    nproc = int(params.get("nproc", 1))
    started = time.monotonic()
    if nproc > 1:
        result = _run_torchrun(spec, nproc, progress, log)
    else:
        result = run_spec(spec, progress=progress, log=log)
    chosen = Path(result["best_checkpoint"] or result["last_checkpoint"])
    ckpt = read_checkpoint(chosen)
    bad = non_finite_tensors(ckpt["state_dict"])
    if bad:
        raise DetectorError(f"{chosen}: training produced non-finite weights ({bad[0]} and"
                            f" {len(bad) - 1} more); the model is not registered")
    spec["build"] = result.get("build") or spec["build"]
    name = params.get("name") or f"{spec['build']['arch']}-{spec['build']['backbone']}"
    dest = models_dir(store) / f"{name}-{int(time.time())}-{job_id or os.getpid()}.pt"
    shutil.copy2(chosen, dest)
    val_map50 = result["best_map50"]
    metrics = plain({"val_map50": val_map50, "history": result["history"],
                     "train_seconds": time.monotonic() - started,
                     "iterations": result["iterations"], "train_s": result.get("train_s"),
                     "step_s_per_image": result.get("step_s_per_image"),
                     "anchor_fit": result.get("anchor_fit"),
                     "stopped_by_budget": result["stopped_by_budget"]})
    model_id = store.models.add(
        TASK, spec["build"]["arch"], spec["build"]["backbone"], spec["classes"], str(dest),
        name=name, metrics=metrics, config=plain({"build": spec["build"], "train": spec["train"],
                                                  "data": spec["data"], "nproc": nproc}),
        parent_id=spec.get("parent_id"), job_id=job_id,
    )
    promoted = False
    if params.get("promote", True):
        active = store.models.active(TASK)
        active_map = (active.get("metrics") or {}).get("val_map50") if active else None
        if val_map50 is not None and (active_map is None or val_map50 > active_map):
            store.models.activate(model_id)
            promoted = True
            log(f"model {model_id} promoted to active (val mAP@0.5 {val_map50:.4f}"
                f" > {active_map if active_map is not None else 'none'})")
    log(f"registered model {model_id} ({name}) from {chosen.name}: {dest}")
    return plain({"model_id": model_id, "checkpoint": str(dest), "val_map50": val_map50,
                  "promoted": promoted, "epochs": len(result["history"]),
                  "iterations": result["iterations"], "train_s": result.get("train_s"),
                  "step_s_per_image": result.get("step_s_per_image"),
                  "anchor_fit": result.get("anchor_fit"), "build": spec["build"],
                  "stopped_by_budget": result["stopped_by_budget"],
                  "history": result["history"], "from": ckpt.get("train_state", {})})


def _load(store: Any, ref: int | str | None, **overrides: Any) -> tuple[dict | None, Any, dict]:
    row, path = resolve_model(store, ref)
    model, ckpt = load_detector(path, store_classes=store_class_names(store),
                                for_inference=True, **overrides)
    return row, model, ckpt


def load_model(store: Any, ref: int | str | None = None, *, fast: bool = False,
               **options: Any) -> tuple[Any, list[str]]:
    """The model a consumer (the live pipeline) runs: the active detector by default, checked
    against the store's classes; ``fast`` applies the live preset (fewer proposals), options go
    to ``set_inference_options`` (score_thresh, nms_thresh, proposals, detections)."""
    from inference.detection.builders import FAST_DETECTIONS, FAST_PROPOSALS, set_inference_options

    _, model, ckpt = _load(store, ref)
    if fast:
        set_inference_options(model, proposals=FAST_PROPOSALS[1], detections=FAST_DETECTIONS)
        model.rpn._pre_nms_top_n["testing"] = FAST_PROPOSALS[0]
    if options:
        set_inference_options(model, **options)
    return model, list(ckpt["classes"])


def evaluate(
    store: Any, ref: int | str | None, *, split: str = "test", score_thresh: float = 0.5,
    batch_size: int = 2, limit: int | None = None, progress: ProgressFn | None = None,
    job_id: int | None = None, threads: int | None = None,
) -> dict:
    """Evaluate a model on a split; store the metrics with the model and as a run."""
    progress = progress or _quiet
    if threads:
        torch.set_num_threads(int(threads))
    row, model, ckpt = _load(store, ref)
    data = StoreDetections(store, split, classes=ckpt["classes"], limit=limit,
                           masks=has_mask_head(model))
    if len(data) == 0:
        raise DetectorError(f"split '{split}' has no images to evaluate on")
    run_id = store.runs.add(row["id"] if row else None, "evaluate",
                           params={"split": split, "score_thresh": score_thresh,
                                   "images": len(data)}, job_id=job_id)
    metrics = evaluate_model(
        model, data, ckpt["classes"], score_thresh=score_thresh, batch_size=batch_size,
        progress=lambda done, total: progress(done / total, f"evaluated {done}/{total} images"),
    )
    metrics = plain(metrics)
    store.runs.finish(run_id, metrics)
    if row is not None:
        current = dict(row.get("metrics") or {})
        current.setdefault("eval", {})[split] = metrics
        current[f"{split}_map50"] = metrics["map50"]
        store.models.update(row["id"], metrics=current)
    metrics["run_id"] = run_id
    return metrics


def detections_of(out: dict[str, torch.Tensor], classes: Sequence[str],
                  score_thresh: float) -> list[dict[str, Any]]:
    """One image's model output as detection rows (class_name, x1, y1, x2, y2, score), each
    with its ``mask`` (a stored RLE dict of the image's size, labeling.masks) when the model
    has a mask head; only detections scoring ``score_thresh`` or more, of a known class."""
    keep = [i for i, (lab, s) in enumerate(zip(out["labels"], out["scores"], strict=True))
            if float(s) >= score_thresh and 1 <= int(lab) <= len(classes)]
    masks = rle_masks(out["masks"][keep]) if "masks" in out and keep else None
    dets = []
    for n, i in enumerate(keep):
        b = out["boxes"][i]
        det: dict[str, Any] = {"class_name": classes[int(out["labels"][i]) - 1],
                               "x1": float(b[0]), "y1": float(b[1]), "x2": float(b[2]),
                               "y2": float(b[3]), "score": float(out["scores"][i])}
        if masks is not None:
            det["mask"] = masks[n]
        dets.append(det)
    return dets


def detect(
    store: Any, ref: int | str | None, *, split: str | None = None,
    image_ids: Sequence[int] | None = None, source: str | None = None,
    score_thresh: float = 0.5, nms_thresh: float = 0.5,
    batch_size: int = 4, progress: ProgressFn | None = None, job_id: int | None = None,
    proposals: int | None = None, threads: int | None = None,
) -> dict:
    """Run a model over images (ids, or a split, or all) in batches; one run, rows per image."""
    from inference.detection.builders import set_inference_options

    progress = progress or _quiet
    if threads:
        torch.set_num_threads(int(threads))
    row, model, ckpt = _load(store, ref)
    set_inference_options(model, score_thresh=score_thresh, nms_thresh=nms_thresh,
                          proposals=proposals)
    classes = ckpt["classes"]
    check_classes(classes, store_class_names(store), "model")
    ids = (list(image_ids) if image_ids is not None
           else list(store.images.ids(split=split, source=source)))
    if not ids:
        raise DetectorError(f"no images to run on (split={split!r}, source={source!r})")
    run_id = store.runs.add(row["id"] if row else None, "detect",
                           params={"split": split, "source": source, "images": len(ids),
                                   "score_thresh": score_thresh, "nms_thresh": nms_thresh},
                           job_id=job_id)
    total = 0
    started = time.perf_counter()
    try:
        for k in range(0, len(ids), batch_size):
            chunk = ids[k:k + batch_size]
            images = [to_tensor(store.images.load_rgb(i)) for i in chunk]
            with torch.inference_mode():
                outs = model(images)
            for image_id, out in zip(chunk, outs, strict=True):
                dets = detections_of(out, classes, score_thresh)
                total += store.detections.add(run_id, image_id, dets)
            done = min(k + batch_size, len(ids))
            progress(done / len(ids), f"detected {done}/{len(ids)} images, {total} detections")
    except BaseException:
        store.runs.finish(run_id, {"detections": total, "interrupted": True}, state="failed")
        raise
    seconds = time.perf_counter() - started
    summary = {"run_id": run_id, "images": len(ids), "detections": total,
               "images_per_s": len(ids) / seconds if seconds > 0 else None}
    store.runs.finish(run_id, summary)
    return summary
