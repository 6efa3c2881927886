"""Training: a few steps lower the loss; phases 1-2-3 run; best/last checkpoints are written."""

from __future__ import annotations

import pytest
import torch

from inference.detection.builders import build_detector
from inference.detection.checkpoint import load_detector, read_checkpoint
from inference.detection.errors import DetectorError
from inference.detection.toy import toy_samples
from inference.detection.train import TrainConfig, train

CLASSES = ["stairs", "glass_door"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _build(arch: str) -> tuple[torch.nn.Module, dict]:
    cfg = {"arch": arch, "backbone": "mobilenet_v3", "num_classes": 3, "min_size": 96,
           "rpn_pre_nms_top_n_test": 50, "rpn_post_nms_top_n_test": 50,
           "rpn_pre_nms_top_n_train": 200, "rpn_post_nms_top_n_train": 100,
           "box_batch_size_per_image": 32, "representation_size": 128}
    torch.manual_seed(0)
    return build_detector(**cfg), cfg


def test_training_steps_lower_the_loss_on_a_fixed_batch() -> None:
    model, _ = _build("baseline")
    data = toy_samples(2, seed=1)
    images = [data[i][0] for i in range(2)]
    targets = [{k: data[i][1][k] for k in ("boxes", "labels")} for i in range(2)]
    opt = torch.optim.SGD(model.parameters(), lr=0.01, momentum=0.9)
    model.train()
    losses = []
    for step in range(8):
        torch.manual_seed(step)  # same proposal sampling noise level each step
        loss = sum(model(images, targets).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-2:]) / 2 < 0.8 * losses[0], losses


def test_three_phases_write_checkpoints_and_history(tmp_path) -> None:
    model, cfg = _build("context")
    data = toy_samples(2, seed=2)
    val = toy_samples(1, seed=3)
    logs: list[str] = []
    fractions: list[float] = []
    result = train(
        model, data, val, classes=CLASSES, build_config=cfg,
        config=TrainConfig(phases=(1, 2, 3), epochs=1, warmup_iters=2, lr=0.01),
        work_dir=tmp_path, log=logs.append, progress=lambda f, m: fractions.append(f),
    )
    assert [(h["phase"], h["epoch"]) for h in result["history"]] == [(1, 1), (2, 1), (3, 1)]
    assert all("val_map50" in h for h in result["history"])
    assert any("loss_presence" in line for line in logs)  # phase 2's image-level loss
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    last = read_checkpoint(tmp_path / "last.pt")
    assert last["classes"] == CLASSES and last["arch"] == "context"
    assert last["train_state"]["phase_index"] == 3
    loaded, ckpt = load_detector(tmp_path / "last.pt", store_classes=CLASSES)
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    assert (tmp_path / "best.pt").is_file() == (result["best_map50"] is not None)


def test_phase_3_changes_only_context_parts(tmp_path) -> None:
    model, cfg = _build("context")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    train(model, toy_samples(2, seed=4), None, classes=CLASSES, build_config=cfg,
          config=TrainConfig(phases=(3,), epochs=1, warmup_iters=1, lr=0.01), work_dir=tmp_path)
    after = model.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed, "phase 3 trained nothing"
    assert all(k.startswith("roi_heads.") for k in changed), sorted(changed)[:5]
    assert any(k.startswith("roi_heads.context_encoder.") for k in changed)


def test_context_phases_refused_for_baseline(tmp_path) -> None:
    model, cfg = _build("baseline")
    with pytest.raises(DetectorError, match="phase 2"):
        train(model, toy_samples(2), None, classes=CLASSES, build_config=cfg,
              config=TrainConfig(phases=(1, 2)), work_dir=tmp_path)


def test_time_budget_is_a_schedule_every_phase_fits(tmp_path) -> None:
    """With a budget every phase runs (its share of the time), however small the budget."""
    model, cfg = _build("context")
    data = toy_samples(4, seed=6)
    shared = train(model, data, None, classes=CLASSES, build_config=cfg,
                   config=TrainConfig(phases=(1, 2, 3), epochs=5, warmup_iters=1,
                                      time_budget_s=1e-3, phase_budget=(0.7, 0.1, 0.2)),
                   work_dir=tmp_path / "a")
    assert [(h["phase"], h["iterations"]) for h in shared["history"]] == [(1, 1), (2, 1), (3, 1)]
    assert shared["stopped_by_budget"]
    default = train(model, data, None, classes=CLASSES, build_config=cfg,
                    config=TrainConfig(phases=(1, 2, 3), epochs=5, warmup_iters=1,
                                       time_budget_s=1e-3), work_dir=tmp_path / "b")
    assert [h["phase"] for h in default["history"]] == [1, 2, 3]
