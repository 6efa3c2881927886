"""Folding the frozen batch norm into the convolutions (inference.detection.fold) changes
nothing a user sees: the same boxes, labels and scores, from a model loaded for inference."""

from __future__ import annotations

import copy

import torch

from inference.detection.builders import build_detector
from inference.detection.checkpoint import load_detector, save_checkpoint
from inference.detection.fold import fold_frozen_batchnorm


def _detections(model: torch.nn.Module, image: torch.Tensor) -> dict:
    with torch.inference_mode():
        return model([image])[0]


def test_folded_lite0_detector_gives_the_same_detections() -> None:
    torch.manual_seed(0)
    model = build_detector(arch="context", num_classes=4, min_size=160, fast=True,
                           box_score_thresh=0.0, box_detections_per_img=20).eval()
    folded = copy.deepcopy(model)
    n = fold_frozen_batchnorm(folded)
    norms = sum(type(m).__name__ == "FrozenBatchNormAct2d" for m in model.modules())
    assert n == norms and n > 40  # every norm of the Lite0 body
    assert not any(type(m).__name__ == "FrozenBatchNormAct2d" for m in folded.modules())
    image = torch.rand(3, 120, 160, generator=torch.Generator().manual_seed(1))
    a, b = _detections(model, image), _detections(folded, image)
    body_a = model.backbone.body(image[None])
    body_b = folded.backbone.body(image[None])
    for x, y in zip(body_a, body_b, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-4)
    assert len(a["boxes"]) == len(b["boxes"]) > 0
    torch.testing.assert_close(a["boxes"], b["boxes"], rtol=1e-3, atol=1e-2)
    torch.testing.assert_close(a["scores"], b["scores"], rtol=1e-3, atol=1e-4)
    assert torch.equal(a["labels"], b["labels"])


def test_backbones_without_frozen_norms_are_left_alone() -> None:
    model = build_detector(arch="baseline", backbone="mobilenet_v3", num_classes=3,
                           min_size=64).eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    assert fold_frozen_batchnorm(model) == 0
    after = model.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_loading_for_inference_folds_and_a_plain_load_does_not(tmp_path) -> None:
    torch.manual_seed(0)
    model = build_detector(arch="baseline", num_classes=3, min_size=96)
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, classes=["a", "b"],
                    config={"arch": "baseline", "backbone": "efficientnet_lite0",
                            "num_classes": 3, "min_size": 96})
    plain, _ = load_detector(path)
    fast, _ = load_detector(path, for_inference=True)
    has_norms = [any(type(m).__name__ == "FrozenBatchNormAct2d" for m in x.modules())
                 for x in (plain, fast)]
    assert has_norms == [True, False]
