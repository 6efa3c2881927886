"""The Mask R-CNN head on both two-stage arms (inference.detection.mask_head): it builds, learns
only from instances with masks, overfits toy masks, survives a checkpoint round trip and BN
folding, and its predictions become RLE masks of the image size."""

from __future__ import annotations

import pytest
import torch

from inference.detection.builders import build_detector
from inference.detection.checkpoint import load_detector, save_checkpoint
from inference.detection.context import ContextRoIHeads, ContextTwoMLPHead
from inference.detection.data import collate
from inference.detection.errors import DetectorError
from inference.detection.evaluate import compute_metrics, predict
from inference.detection.mask_head import MaskRoIHeads, has_mask_head
from inference.detection.service import detections_of
from inference.detection.toy import toy_samples
from labeling.masks import to_bitmap

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SMALL = {"num_classes": 3, "min_size": 64, "representation_size": 64,
         "rpn_pre_nms_top_n_train": 200, "rpn_post_nms_top_n_train": 100,
         "box_batch_size_per_image": 32, "rpn_pre_nms_top_n_test": 50,
         "rpn_post_nms_top_n_test": 50}


def _targets(batch: list, keys: tuple[str, ...] = ("boxes", "labels", "masks", "has_mask")
             ) -> tuple[list[torch.Tensor], list[dict[str, torch.Tensor]]]:
    images, targets = collate(batch)
    return images, [{k: v for k, v in t.items() if k in keys} for t in targets]


@pytest.mark.parametrize("arch", ["baseline", "context"])
def test_mask_head_builds_on_both_two_stage_arms(arch: str) -> None:
    model = build_detector(arch=arch, masks=True, **SMALL)
    heads = model.roi_heads
    assert isinstance(heads, MaskRoIHeads) and has_mask_head(model)
    assert heads.mask_predictor.mask_fcn_logits.out_channels == 3
    if arch == "context":  # the context stays in the box head; the mask head reads RoIs only
        assert isinstance(heads, ContextRoIHeads)
        assert isinstance(heads.box_head, ContextTwoMLPHead)
    assert not has_mask_head(build_detector(arch=arch, **SMALL))


def test_one_stage_arches_refuse_masks() -> None:
    with pytest.raises(DetectorError, match="two-stage"):
        build_detector(arch="retinanet", masks=True, **{k: SMALL[k] for k in
                                                        ("num_classes", "min_size")})


@pytest.mark.parametrize("arch", ["baseline", "context"])
def test_mask_loss_only_from_instances_with_masks(arch: str) -> None:
    torch.manual_seed(0)
    model = build_detector(arch=arch, masks=True, **SMALL).train()
    data = toy_samples(2, masks=True, seed=5)
    images, targets = _targets([data[0], data[1]])
    targets[1]["has_mask"][:] = False  # image 1: boxes only

    def mask_loss(tg: list[dict[str, torch.Tensor]]) -> torch.Tensor:
        torch.manual_seed(1)
        return model(images, tg)["loss_mask"]

    mixed = mask_loss(targets)
    assert torch.isfinite(mixed) and mixed.item() > 0
    # What an unmasked instance's mask row holds never reaches the loss.
    garbage = [dict(t) for t in targets]
    garbage[1]["masks"] = torch.ones_like(targets[1]["masks"])
    assert mask_loss(garbage).item() == pytest.approx(mixed.item(), abs=1e-7)
    # No target with a mask: an exact zero that still reaches the head (DDP sees it used).
    none = [dict(t, has_mask=torch.zeros_like(t["has_mask"])) for t in targets]
    zero = mask_loss(none)
    assert zero.item() == 0.0
    zero.backward()
    grad = model.roi_heads.mask_predictor.mask_fcn_logits.weight.grad
    assert grad is not None and grad.abs().sum().item() == 0.0
    # Targets without masks at all (a box-only store) train the boxes alone.
    box_only = [{k: t[k] for k in ("boxes", "labels")} for t in targets]
    assert mask_loss(box_only).item() == 0.0


def test_short_overfit_gives_mask_ap_well_above_chance() -> None:
    torch.manual_seed(0)
    model = build_detector(arch="baseline", masks=True, roi_sampling_ratio=1,
                           **dict(SMALL, num_classes=2, representation_size=128))
    data = toy_samples(4, num_classes=1, per_image=1, seed=3, masks=True, unmasked=0.25)
    images, targets = _targets([data[i] for i in range(4)])
    assert [bool(t["has_mask"].any()) for t in targets] == [False, True, True, True]

    def mask_ap() -> float:
        gts, preds, _ = predict(model, data, batch_size=4)
        return compute_metrics(gts, preds, ["a"])["mask_map50"]

    assert mask_ap() < 0.05  # untrained: masks near p = 0.5, thresholded to noise
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=0.02, momentum=0.9, weight_decay=1e-4)
    model.train()
    for step in range(30):
        torch.manual_seed(step)
        loss = sum(model(images, targets).values())
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        opt.step()
    assert mask_ap() > 0.5


def _checkpoint(tmp_path, arch: str) -> tuple[torch.nn.Module, object]:
    torch.manual_seed(0)
    config = {"arch": arch, "backbone": "efficientnet_lite0", "masks": True,
              "box_score_thresh": 0.0, "box_detections_per_img": 10, **SMALL}
    model = build_detector(**config).eval()
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, classes=["a", "b"], config=config)
    return model, path


@pytest.mark.parametrize("arch", ["baseline", "context"])
def test_checkpoint_round_trip_and_folded_bn_keep_the_mask_head(tmp_path, arch: str) -> None:
    model, path = _checkpoint(tmp_path, arch)
    assert torch.load(path, weights_only=True)["config"]["masks"] is True
    loaded, _ = load_detector(path)
    folded, _ = load_detector(path, for_inference=True)
    assert has_mask_head(loaded) and has_mask_head(folded)
    image = torch.rand(3, 60, 80, generator=torch.Generator().manual_seed(2))
    with torch.inference_mode():
        a, b, c = model([image])[0], loaded([image])[0], folded([image])[0]
    assert len(a["boxes"]) > 0 and a["masks"].shape[1:] == (1, 60, 80)
    for key in ("boxes", "scores", "masks"):
        torch.testing.assert_close(a[key], b[key])
    assert len(c["boxes"]) == len(a["boxes"])
    torch.testing.assert_close(c["boxes"], a["boxes"], rtol=1e-3, atol=1e-2)
    torch.testing.assert_close(c["masks"], a["masks"], rtol=1e-3, atol=1e-3)


def test_predictions_carry_rle_masks_of_the_image_size(tmp_path) -> None:
    model, _ = _checkpoint(tmp_path, "baseline")
    image = torch.rand(3, 60, 80, generator=torch.Generator().manual_seed(3))
    with torch.inference_mode():
        out = model([image])[0]
    dets = detections_of(out, ["a", "b"], score_thresh=0.0)
    assert len(dets) == len(out["boxes"]) > 0
    for det, prob in zip(dets, out["masks"], strict=True):
        assert det["mask"]["rle"]["size"] == [60, 80]
        assert (to_bitmap(det["mask"], 60, 80) == (prob[0] > 0.5).numpy()).all()
    box_only = {k: v for k, v in out.items() if k != "masks"}
    assert all("mask" not in d for d in detections_of(box_only, ["a", "b"], 0.0))


def test_a_toy_spec_trains_a_mask_model_that_reports_mask_ap(tmp_path) -> None:
    from inference.detection.evaluate import evaluate_model
    from inference.detection.launch import run_spec

    spec = {"build": {"arch": "context", "backbone": "efficientnet_lite0", "masks": True,
                      **dict(SMALL, num_classes=2)},
            "train": {"phases": [1], "epochs": 1, "batch_size": 2, "lr": 0.01,
                      "warmup_iters": 1},
            "classes": ["a"], "work_dir": str(tmp_path), "fit_anchors": False,
            "data": {"kind": "toy", "n": 2, "val_n": 1, "masks": True, "unmasked": 0.5}}
    result = run_spec(spec)
    model, ckpt = load_detector(result["last_checkpoint"], for_inference=True)
    assert has_mask_head(model) and ckpt["config"]["masks"] is True
    metrics = evaluate_model(model, toy_samples(2, num_classes=1, masks=True, seed=9), ["a"],
                             score_thresh=0.0)
    assert "mask_map50" in metrics and metrics["by_occlusion"]
    assert all("mask_map50" in level for level in metrics["by_occlusion"].values())


def test_cli_and_job_params_carry_masks() -> None:
    from app.cli.detector import _params
    from app.jobs.detector_params import FINETUNE
    from app.jobs.schema import JobParamError
    from inference.detection.service import BUILD_KEYS

    assert "masks" in BUILD_KEYS and _params({"masks": True})["masks"] is True
    assert "masks" not in _params({"masks": None})
    with pytest.raises(JobParamError, match="masks"):
        FINETUNE.validate({"arch": "retinanet", "masks": True})
