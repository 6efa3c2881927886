"""EfficientNet-Lite0 from the pip wheel: the key mapping is checked on real photos, a wrong
file fails loudly, nothing reaches the network, and every backbone x arch trains a step."""

from __future__ import annotations

import socket
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from inference.detection.backbones import (
    key_mapping,
    lite_classifier,
    lukemelas_to_timm,
    sha256_file,
    wheel_weights_path,
)
from inference.detection.builders import ARCHS, BACKBONES, build_detector
from inference.detection.errors import BadWeights

pytestmark = pytest.mark.usefixtures("one_torch_thread")
PHOTOS = Path(__file__).parent / "data" / "imagenet"
# ImageNet-1k indices (timm.data.ImageNetInfo): what the mapped classifier must see in each
# committed crop (sources in tests/data/SOURCES.md). Measured once, then fixed here.
DESK, PRISON, SLIDING_DOOR, FILE_CABINET, WARDROBE, LOUDSPEAKER = 526, 743, 799, 553, 894, 632
EXPECTED_TOP5 = {
    "tum_desk.jpg": {DESK},
    "sun_corridor.jpg": {PRISON, SLIDING_DOOR},
    "sun_door.jpg": {SLIDING_DOOR, WARDROBE},
    "sun_cabinet.jpg": {FILE_CABINET, WARDROBE},
    "ceiling_loudspeaker.jpg": {LOUDSPEAKER},
}
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


def _photo(name: str) -> torch.Tensor:
    rgb = cv2.cvtColor(cv2.imread(str(PHOTOS / name)), cv2.COLOR_BGR2RGB)
    x = (rgb.astype(np.float32) / 255.0 - MEAN) / STD
    return torch.from_numpy(x).permute(2, 0, 1)


@pytest.fixture(scope="module")
def classifier() -> torch.nn.Module:
    return lite_classifier("efficientnet_lite0")


def test_mapped_wheel_weights_classify_real_photos(classifier) -> None:
    batch = torch.stack([_photo(n) for n in EXPECTED_TOP5])
    with torch.no_grad():
        top5 = classifier(batch).softmax(dim=1).topk(5).indices.tolist()
    for (name, expected), got in zip(EXPECTED_TOP5.items(), top5, strict=True):
        assert expected <= set(got), (name, got)
    assert top5[0][0] == DESK  # the whole TUM desk scene: "desk", not just somewhere in top-5


def test_a_random_network_does_not_pass_the_photo_check() -> None:
    """The photo check can fail: the same network without the wheel's weights misses."""
    from inference.detection.backbones import create_lite

    torch.manual_seed(0)
    net = create_lite("efficientnet_lite0", features=False).eval()
    batch = torch.stack([_photo(n) for n in EXPECTED_TOP5])
    with torch.no_grad():
        top5 = net(batch).topk(5).indices.tolist()
    hits = sum(expected <= set(got) for expected, got in zip(EXPECTED_TOP5.values(), top5,
                                                              strict=True))
    assert hits <= 1


def test_mapping_is_one_for_one_and_fails_loudly(tmp_path) -> None:
    from inference.detection.backbones import create_lite

    path = wheel_weights_path("efficientnet_lite0")
    state = torch.load(path, map_location="cpu", weights_only=True)
    net = create_lite("efficientnet_lite0", features=False)
    mapping = key_mapping([len(s) for s in net.blocks])
    assert len(set(mapping.values())) == len(mapping)  # no two sources share a destination
    mapped = lukemelas_to_timm(state, net, path)
    target = {k for k in net.state_dict() if not k.endswith("num_batches_tracked")}
    assert set(mapped) == target
    # The wheel's tensors in its own order land on timm's in timm's order (same network).
    src = [k for k in state if not k.endswith("num_batches_tracked")]
    assert [mapping[k] for k in src] == [k for k in net.state_dict()
                                        if not k.endswith("num_batches_tracked")]

    missing = dict(state)
    del missing["_blocks.7._depthwise_conv.weight"]
    with pytest.raises(BadWeights, match=r"_blocks\.7\._depthwise_conv\.weight"):
        lukemelas_to_timm(missing, net, path)
    misshaped = dict(state)
    misshaped["_blocks.3._project_conv.weight"] = torch.zeros(3, 3, 1, 1)
    with pytest.raises(BadWeights, match=r"_blocks\.3\._project_conv\.weight has shape"):
        lukemelas_to_timm(misshaped, net, path)
    surplus = dict(state)
    surplus["_blocks.16._depthwise_conv.weight"] = torch.zeros(1)
    with pytest.raises(BadWeights, match="unexpected"):
        lukemelas_to_timm(surplus, net, path)
    # The same checks when the file is given as --backbone-weights, in either key style.
    bad = tmp_path / "bad.pth"
    torch.save(misshaped, bad)
    with pytest.raises(BadWeights, match="bad.pth"):
        build_detector(arch="baseline", num_classes=3, backbone_weights=bad)
    timm_style = tmp_path / "timm.pth"
    torch.save(net.state_dict(), timm_style)
    model = build_detector(arch="baseline", num_classes=3, backbone_weights=timm_style)
    assert model.backbone_sha256 == sha256_file(timm_style)


def test_pretrained_default_reads_the_wheel_and_nothing_else(monkeypatch) -> None:
    """Building the default detector opens no socket (no hub download) and records the
    weights' digest; the body's batch norm is frozen and the stem is frozen."""
    from timm.layers import FrozenBatchNormAct2d

    def refuse(*_a, **_k):
        raise AssertionError("the detector build tried to use the network")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    model = build_detector(arch="context", num_classes=3)
    assert model.backbone_sha256 == sha256_file(wheel_weights_path("efficientnet_lite0"))
    body = model.backbone.body
    assert isinstance(body.bn1, FrozenBatchNormAct2d)
    assert not any(p.requires_grad for p in body.conv_stem.parameters())
    assert not any(p.requires_grad for p in body.blocks[1].parameters())
    assert all(p.requires_grad for p in body.blocks[6].parameters())
    assert model.roi_heads.context_level == "2"  # the stride-32 map
    expected = lite_classifier("efficientnet_lite0").state_dict()
    assert torch.equal(body.blocks[4][0].conv_dw.weight, expected["blocks.4.0.conv_dw.weight"])
    random = build_detector(arch="baseline", num_classes=3, pretrained=False)
    assert random.backbone_sha256 is None
    assert not torch.equal(random.backbone.body.blocks[4][0].conv_dw.weight,
                           expected["blocks.4.0.conv_dw.weight"])


@pytest.mark.parametrize("backbone", BACKBONES)
@pytest.mark.parametrize("arch", ARCHS)
def test_every_backbone_and_arch_trains_a_step(arch: str, backbone: str) -> None:
    torch.manual_seed(0)
    model = build_detector(arch=arch, backbone=backbone, num_classes=3, min_size=64,
                           representation_size=32, rpn_pre_nms_top_n_train=50,
                           rpn_post_nms_top_n_train=20, box_batch_size_per_image=8)
    model.train()
    target = {"boxes": torch.tensor([[8.0, 6.0, 40.0, 58.0]]), "labels": torch.tensor([2])}
    params = [p for p in model.parameters() if p.requires_grad]
    before = [p.detach().clone() for p in params]
    opt = torch.optim.SGD(params, lr=0.01)
    # two images: SSDlite's extra layers batch-normalise 1x1 maps, which needs more than one
    losses = model([torch.rand(3, 64, 72), torch.rand(3, 64, 72)], [target, target])
    loss = sum(losses.values())
    assert torch.isfinite(loss)
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert any(not torch.equal(a, b) for a, b in zip(before, params, strict=True))
