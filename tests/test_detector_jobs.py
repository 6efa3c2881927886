"""Detector jobs through the real worker and store: finetune registers a model, detect writes
rows, evaluate stores metrics with the model; checkpoints with other classes are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from app.jobs.worker import Worker
from inference.detection.checkpoint import load_detector
from inference.detection.errors import ClassMismatch
from inference.detection.toy import toy_samples

USED = ["staircase", "glass_door"]  # drawn classes; the model's classes are the whole taxonomy
TINY = {"min_size": 64, "rpn_pre_nms_top_n_test": 30, "rpn_post_nms_top_n_test": 30,
        "rpn_pre_nms_top_n_train": 100, "rpn_post_nms_top_n_train": 50,
        "box_batch_size_per_image": 16, "representation_size": 64, "threads": 1}


def _fill(store, n_train: int = 2, n_val: int = 2) -> None:
    levels = ["low", "medium", "high"]
    for split, n, seed in (("train", n_train, 0), ("val", n_val, 1), ("test", n_val, 2)):
        data = toy_samples(n, width=84, height=64, seed=seed)
        for i in range(n):
            image_id = store.images.add(data.images[i], split=split, source="synthetic",
                                       name=f"{split}{i}.png")
            for j, (b, lab) in enumerate(zip(data.boxes[i], data.labels[i], strict=True)):
                store.boxes.add(image_id, USED[lab - 1], *map(float, b),
                              occlusion=levels[(i + j) % 3])


def _run(store, kind: str, params: dict) -> dict:
    job_id = store.jobs.enqueue(kind, params, max_attempts=1)
    worker = Worker(store.path, lease_s=60)
    try:
        assert worker.run_one() == job_id
    finally:
        worker.close()
    job = store.jobs.get(job_id)
    assert job["state"] == "done", (job.get("error"), job.get("log", "")[-2000:])
    return job


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_finetune_detect_evaluate_jobs(store) -> None:
    _fill(store)
    job = _run(store, "finetune", {"arch": "baseline", "backbone": "mobilenet_v3", "epochs": 1,
                                   "warmup_iters": 1, "augment": False, **TINY})
    result = job["result"]
    model = store.models.get(result["model_id"])
    assert model["task"] == "detector" and model["classes"] == store.classes.names()
    assert model["arch"] == "baseline" and model["job_id"] == job["id"]
    assert Path(model["checkpoint"]).is_file()
    assert Path(model["checkpoint"]).parent == Path(store.media_dir) / "models"
    assert "epoch 1 done" in job["log"] and "loss" in job["log"]
    if result["val_map50"] is not None:  # promoted: there was no active model
        assert result["promoted"] and store.models.active("detector")["id"] == model["id"]

    det = _run(store, "detect", {"model": model["id"], "split": "test", "score_thresh": 0.0})
    run_id = det["result"]["run_id"]
    assert store.runs.get(run_id)["kind"] == "detect" and store.runs.get(run_id)["state"] == "done"
    rows = store.detections.of_run(run_id)
    assert len(rows) == det["result"]["detections"] > 0
    assert {r["class_name"] for r in rows} <= set(store.classes.names())
    assert all(r["x2"] > r["x1"] and r["score"] is not None for r in rows)

    ev = _run(store, "evaluate", {"model": model["id"], "split": "test"})
    m = ev["result"]
    assert set(m["per_class"]) == set(store.classes.names()) and "by_occlusion" in m
    assert m["per_class"]["escalator"]["num_gt"] == 0
    stored = store.models.get(model["id"])["metrics"]
    assert stored["eval"]["test"]["map50"] == m["map50"]
    assert store.runs.get(m["run_id"])["metrics"]["num_images"] == 2

    # The live pipeline's entry: the model with the fast preset.
    from inference.detection.service import load_model

    live, classes = load_model(store, model["id"], fast=True)
    assert classes == store.classes.names() and live.rpn._post_nms_top_n["testing"] == 50


def test_cli_model_commands_eval_and_detect(store, tmp_path, capsys) -> None:
    from app.cli.main import main

    _fill(store)
    db = ["--db", str(store.path)]
    assert main([*db, "train", "--arch", "ssdlite", "--epochs", "1", "--warmup-iters", "1",
                 "--min-size", "64", "--no-promote", "--threads", "1",
                 "--work-dir", str(tmp_path / "w")]) == 0
    model_id = store.models.find("detector")[-1]["id"]
    assert store.models.active("detector") is None  # --no-promote
    assert main([*db, "model", "activate", str(model_id)]) == 0
    assert store.models.active("detector")["id"] == model_id
    capsys.readouterr()
    assert main([*db, "model", "list"]) == 0
    listing = capsys.readouterr().out
    assert any(line.split()[:2] == ["*", str(model_id)] for line in listing.splitlines())
    assert main([*db, "eval", "--split", "test"]) == 0  # the active model
    table = capsys.readouterr().out
    assert "mAP@0.5" in table and "staircase" in table and "occlusion" in table
    assert main([*db, "detect", "--split", "test", "--score-thresh", "0"]) == 0
    assert "detections on 2 images" in capsys.readouterr().out
    out = tmp_path / "exported.pt"
    assert main([*db, "model", "export", str(model_id), str(out)]) == 0
    assert torch.load(out, weights_only=True)["classes"] == store.classes.names()
    assert main([*db, "model", "show", str(model_id)]) == 0
    assert '"arch": "ssdlite"' in capsys.readouterr().out
    assert main([*db, "eval", "--model", "9999"]) == 1  # a clear error, not a traceback
    assert "9999" in capsys.readouterr().err
    # Fine-tune from our own checkpoint: the new model records its parent.
    assert main([*db, "train", "--arch", "ssdlite", "--epochs", "1", "--warmup-iters", "1",
                 "--min-size", "64", "--no-promote", "--threads", "1", "--weights",
                 str(model_id), "--work-dir", str(tmp_path / "w2")]) == 0
    child = store.models.find("detector")[-1]
    assert child["id"] != model_id and child["parent_id"] == model_id


def test_checkpoint_with_other_classes_is_refused(store, tmp_path) -> None:
    from inference.detection.builders import build_detector
    from inference.detection.checkpoint import save_checkpoint

    cfg = {"arch": "baseline", "backbone": "mobilenet_v3", "num_classes": 3, "min_size": 64,
           "representation_size": 32}
    path = save_checkpoint(tmp_path / "m.pt", build_detector(**cfg),
                           classes=["stairs", "escalator"], config=cfg)
    with pytest.raises(ClassMismatch) as e:
        load_detector(path, store_classes=["stairs", "glass_door"])
    assert "only in checkpoint: ['escalator']" in str(e.value)
    assert "only in store: ['glass_door']" in str(e.value)
    with pytest.raises(ClassMismatch, match="different order"):
        load_detector(path, store_classes=["escalator", "stairs"])
    model, ckpt = load_detector(path, store_classes=["stairs", "escalator"])
    assert ckpt["input_size"] == 64 and not model.training
    # A detect job naming that checkpoint fails for good, with the difference in its error.
    store.images.add(np.zeros((32, 32, 3), np.uint8), split="test", source="synthetic")
    job_id = store.jobs.enqueue("detect", {"model": str(path)}, max_attempts=3)
    worker = Worker(store.path, lease_s=60)
    try:
        worker.run_one()
    finally:
        worker.close()
    job = store.jobs.get(job_id)
    assert job["state"] == "failed" and "classes differ" in (job.get("error") or "")
    assert job["attempts"] == 1  # not retried: a mismatch will not fix itself
