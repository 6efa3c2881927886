"""A budget is a schedule: warm-up, decay and every phase fit the time given, validation runs
at regular points; anchors are fitted to the boxes and stored; a non-finite loss stops
training naming the step, and nothing non-finite is ever registered or reported."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from inference.detection.anchors import box_shapes, coverage, fit_anchors
from inference.detection.builders import build_detector
from inference.detection.checkpoint import read_checkpoint
from inference.detection.errors import DetectorError
from inference.detection.launch import run_spec
from inference.detection.toy import toy_samples
from inference.detection.train import TrainConfig, lr_factor, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CLASSES = ["stairs", "glass_door"]
TINY = {"arch": "baseline", "backbone": "mobilenet_v3", "num_classes": 3, "min_size": 64,
        "rpn_pre_nms_top_n_test": 30, "rpn_post_nms_top_n_test": 30,
        "rpn_pre_nms_top_n_train": 100, "rpn_post_nms_top_n_train": 50,
        "box_batch_size_per_image": 16, "representation_size": 64}


def test_lr_warms_up_then_decays_to_its_floor_over_the_phase() -> None:
    cfg = TrainConfig(lr=0.02, warmup_frac=0.1, final_lr_factor=0.02)
    assert lr_factor(cfg, 0.0, 0, 0) == pytest.approx(cfg.warmup_factor)
    assert lr_factor(cfg, 0.1, 30, 0) == pytest.approx(1.0, abs=0.03)
    values = [lr_factor(cfg, p, 0, 0) for p in np.linspace(0.1, 1.0, 20)]
    assert values == sorted(values, reverse=True)
    assert lr_factor(cfg, 1.0, 0, 0) == pytest.approx(0.02)


def test_budget_run_finishes_its_schedule_and_validates_regularly(tmp_path) -> None:
    torch.manual_seed(0)
    model = build_detector(**TINY)
    data = toy_samples(4, width=84, height=64, seed=1)
    val = toy_samples(2, width=84, height=64, seed=2)
    cfg = TrainConfig(batch_size=2, time_budget_s=4.0, val_points=3, lr=0.01)
    result = train(model, data, val, classes=CLASSES, build_config=TINY, config=cfg,
                   work_dir=tmp_path)
    validated = [h for h in result["history"] if "val_map50" in h]
    assert len(validated) == 3  # two regular points and the end of the phase
    assert [h["trained_s"] for h in validated] == sorted(h["trained_s"] for h in validated)
    assert validated[0]["trained_s"] < 0.5 * cfg.time_budget_s
    # The schedule ran to its end in the budget: the last lr is the decayed floor's.
    assert result["history"][-1]["lr"] == pytest.approx(cfg.lr * cfg.final_lr_factor, rel=0.5)
    assert cfg.time_budget_s <= result["train_s"] < cfg.time_budget_s + 2.0
    assert result["iterations"] > 3 and result["step_s_per_image"] > 0
    assert result["history"][0]["epoch"] >= 1


def test_non_finite_loss_stops_training_naming_the_step(tmp_path) -> None:
    torch.manual_seed(0)
    model = build_detector(**TINY)
    with torch.no_grad():
        model.rpn.head.conv[0][0].weight.fill_(float("nan"))
    with pytest.raises(DetectorError, match=r"step 1 .*loss is nan"):
        train(model, toy_samples(2, seed=1), None, classes=CLASSES, build_config=TINY,
              config=TrainConfig(epochs=1), work_dir=tmp_path)
    for bad in (float("nan"), float("inf"), -0.1, 0.0):
        with pytest.raises(DetectorError, match="lr"):
            TrainConfig(lr=bad)


def test_nan_lr_is_refused_at_submit_and_by_training(store) -> None:
    """A NaN learning rate never reaches a worker (the schema refuses it, naming the field),
    and training itself refuses it too (a checkpoint or direct call cannot smuggle it in)."""
    from app.jobs.schema import JobParamError
    from app.jobs.submit import submit_job
    from inference.detection.errors import DetectorError
    from inference.detection.train import TrainConfig

    with pytest.raises(JobParamError, match="lr"):
        submit_job(store, "finetune", {"arch": "baseline", "lr": float("nan"), "epochs": 1})
    assert store.jobs.find() == [] and store.models.find("detector") == []
    with pytest.raises(DetectorError, match="lr"):
        TrainConfig(lr=float("nan"))


def test_anchors_fit_tall_thin_boxes() -> None:
    rng = np.random.default_rng(0)
    w = rng.uniform(30, 60, 300)
    h = w * rng.uniform(3.0, 4.0, 300)
    boxes = [np.stack([np.zeros(300), np.zeros(300), w, h], axis=1)]
    wh = box_shapes(boxes, [(640, 480)], 416, 693)
    assert np.allclose(wh[:, 0], w * 416 / 480)
    fit = fit_anchors(wh, 4, (32, 64, 128, 256), (0.5, 1.0, 2.0))
    assert fit.fitted and max(fit.ratios) > 3.0 and fit.sizes == sorted(fit.sizes)
    assert fit.mean_iou > fit.default_mean_iou + 0.2
    assert coverage(wh, fit.sizes, fit.ratios)[0] == fit.bpr
    few = fit_anchors(wh[:5], 4, (32, 64, 128, 256), (0.5, 1.0, 2.0))
    assert not few.fitted and few.sizes == [32, 64, 128, 256]


def test_fitted_anchors_are_used_and_stored(tmp_path) -> None:
    spec = {"build": {**TINY, "arch": "context", "backbone": "efficientnet_lite0",
                      "pretrained": False, "min_size": 96},
            "train": {"phases": [1], "epochs": 1, "batch_size": 2},
            "classes": CLASSES, "work_dir": str(tmp_path), "seed": 0, "threads": 1,
            "data": {"kind": "toy", "n": 24, "val_n": 0, "seed": 3, "width": 96,
                     "height": 96}}
    result = run_spec(spec)
    fit = result["anchor_fit"]
    assert fit["fitted"] and fit["boxes"] == 48
    ckpt = read_checkpoint(tmp_path / "last.pt")
    assert ckpt["config"]["anchor_sizes"] == fit["sizes"]
    assert ckpt["config"]["anchor_ratios"] == fit["ratios"]
    json.dumps(result, allow_nan=False)  # plain: no NaN, no infinity
    from inference.detection.checkpoint import load_detector

    model, _ = load_detector(tmp_path / "last.pt")
    gen = model.rpn.anchor_generator
    assert [s[0] for s in gen.sizes] == fit["sizes"]
    assert [float(r) for r in gen.aspect_ratios[0]] == pytest.approx(fit["ratios"])
    assert not any(math.isnan(float(v.float().sum())) for v in model.state_dict().values())
