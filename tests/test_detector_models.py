"""Every arch x backbone builds and runs; the FC-split context head is the paper's concat."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from inference.detection.builders import ARCHS, BACKBONES, build_detector
from inference.detection.context import ContextEncoder, ContextRoIHeads, ContextTwoMLPHead
from inference.detection.errors import BadWeights, DetectorError

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("backbone", BACKBONES)
@pytest.mark.parametrize("arch", ARCHS)
def test_every_arch_and_backbone_detects_in_torchvision_format(arch: str, backbone: str) -> None:
    torch.manual_seed(0)
    model = build_detector(arch=arch, backbone=backbone, num_classes=4, min_size=64,
                           representation_size=64).eval()
    with torch.no_grad():
        out = model([torch.rand(3, 60, 80), torch.rand(3, 70, 56)])
    assert len(out) == 2
    for o in out:
        assert set(o) == {"boxes", "labels", "scores"}
        assert o["boxes"].shape[1] == 4 and o["boxes"].shape[0] == o["labels"].shape[0]
        if len(o["labels"]):
            assert o["labels"].min() >= 1 and o["labels"].max() <= 3
    if arch == "context":
        assert isinstance(model.roi_heads, ContextRoIHeads)
        # The RPN sees the same feature levels as the baseline's: no context entry.
        feats = model.backbone(torch.rand(1, 3, 64, 96))
        assert model.rpn.anchor_generator.num_anchors_per_location().__len__() == len(feats)


def test_context_encoder_has_two_dilated_512_filter_branches() -> None:
    enc = ContextEncoder(256, 256, dilations=(1, 3))
    assert [b.out_channels for b in enc.branches] == [512, 512]
    assert [b.dilation for b in enc.branches] == [(1, 1), (3, 3)]
    assert enc(torch.rand(2, 256, 5, 7)).shape == (2, 256)
    assert isinstance(ContextEncoder(512, 512).project, torch.nn.Identity)


def test_context_encoder_equals_two_summed_dilated_convs_then_gap() -> None:
    torch.manual_seed(1)
    enc = ContextEncoder(8, 16, filters=12, dilations=(1, 3)).double()
    x = torch.randn(2, 8, 6, 9, dtype=torch.double)
    explicit = F.relu(enc.branches[0](x) + enc.branches[1](x)).mean(dim=(2, 3))
    explicit = enc.project(explicit)
    assert torch.allclose(enc(x), explicit, atol=1e-10)
    with torch.no_grad():  # the cached inference path
        assert torch.allclose(enc(x), explicit, atol=1e-10)
        enc.branches[1].weight.add_(1.0)
        assert not torch.allclose(enc(x), explicit)


def test_fc_split_equals_explicit_concatenation_of_broadcast_context() -> None:
    torch.manual_seed(0)
    c, res, rep = 16, 7, 32
    head = ContextTwoMLPHead(c, res, rep).double()
    counts = [3, 0, 5]
    rois = torch.randn(sum(counts), c, res, res, dtype=torch.double)
    ctx = torch.randn(len(counts), c, dtype=torch.double)
    fast = head(rois, ctx, counts)
    # The paper: broadcast context to 7x7, concat on channels -> 2C x 7 x 7, then fc6, fc7.
    per_roi = torch.cat([ctx[i].expand(n, c) for i, n in enumerate(counts)])
    broadcast = per_roi[:, :, None, None].expand(-1, -1, res, res)
    concat = torch.cat([rois, broadcast], dim=1).flatten(1)
    assert concat.shape[1] == 2 * c * res * res
    h = F.relu(F.linear(concat, head.fc6_weight, head.fc6_roi.bias))
    explicit = F.relu(head.fc7(h))
    assert torch.allclose(fast, explicit, atol=1e-10)
    # Cached inference path agrees too, and follows weight updates.
    with torch.no_grad():
        assert torch.allclose(head(rois, ctx, counts), explicit, atol=1e-10)
        head.fc6_ctx.weight.mul_(2.0)
        changed = head(rois, ctx, counts)
    assert not torch.allclose(changed, explicit)


def test_context_model_trains_context_parts() -> None:
    torch.manual_seed(0)
    model = build_detector(arch="context", backbone="mobilenet_v3", num_classes=3, min_size=96)
    model.train()
    target = {"boxes": torch.tensor([[10.0, 10.0, 60.0, 50.0]]), "labels": torch.tensor([1])}
    losses = model([torch.rand(3, 96, 128)], [target])
    sum(losses.values()).backward()
    enc = model.roi_heads.context_encoder
    assert enc.branches[0].weight.grad is not None and enc.branches[0].weight.grad.abs().sum() > 0
    assert model.roi_heads.box_head.fc6_ctx.weight.grad.abs().sum() > 0


def test_bad_arguments_and_weights_are_named(tmp_path) -> None:
    with pytest.raises(DetectorError, match="yolo"):
        build_detector(arch="yolo", backbone="resnet18", num_classes=3)
    with pytest.raises(DetectorError, match="vgg"):
        build_detector(arch="baseline", backbone="vgg", num_classes=3)
    missing = tmp_path / "none.pth"
    with pytest.raises(BadWeights, match="none.pth"):
        build_detector(arch="baseline", backbone="resnet18", num_classes=3,
                       backbone_weights=missing)


def test_local_backbone_weights_are_loaded(tmp_path) -> None:
    from torchvision.models import resnet18

    torch.manual_seed(3)
    net = resnet18(weights=None)
    path = tmp_path / "r18.pth"
    torch.save(net.state_dict(), path)
    model = build_detector(arch="baseline", backbone="resnet18", num_classes=3,
                           backbone_weights=path)
    body = model.backbone.body
    assert torch.equal(body.conv1.weight, net.conv1.weight)
    assert torch.equal(body.layer4[1].conv2.weight, net.layer4[1].conv2.weight)
    torch.save({"conv1.weight": torch.zeros(1)}, path)
    with pytest.raises(BadWeights, match="does not fit"):
        build_detector(arch="baseline", backbone="resnet18", num_classes=3, backbone_weights=path)


@pytest.mark.parametrize("arch", ARCHS)
def test_detect_time_settings_reach_the_part_that_applies_them(arch: str) -> None:
    """Thresholds and counts set at detect time land where each family reads them (a
    two-stage model's RoI heads and RPN, a one-stage model itself): the cap on detections
    holds on a real forward pass with every score let through."""
    from inference.detection.builders import set_inference_options

    torch.manual_seed(0)
    model = build_detector(arch=arch, backbone="mobilenet_v3", num_classes=4, min_size=64,
                           representation_size=64).eval()
    set_inference_options(model, score_thresh=0.0, nms_thresh=0.9, proposals=30, detections=3)
    target = getattr(model, "roi_heads", model)
    assert (target.score_thresh, target.nms_thresh, target.detections_per_img) == (0.0, 0.9, 3)
    if hasattr(model, "rpn"):
        assert model.rpn._pre_nms_top_n["testing"] == model.rpn._post_nms_top_n["testing"] == 30
    with torch.no_grad():
        out = model([torch.rand(3, 64, 80)])
    assert len(out[0]["boxes"]) <= 3
