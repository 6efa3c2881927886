"""Build every detector this project trains from torchvision parts, never downloading weights.

Two-stage: ``baseline`` (plain Faster R-CNN + FPN) and ``context`` (the same with
``ContextRoIHeads``), either with an optional Mask R-CNN head (``masks=True``, ``mask_head.py``).
One-stage, for the comparison in Chien's thesis: ``retinanet``, ``ssdlite``, ``fcos``.
Backbones: ``efficientnet_lite0`` (the default: timm's network with ImageNet weights from the
pip wheel, ``backbones.py``; FPN over its stride 8/16/32 stages, context on stride
32), ``resnet50`` (the paper's), ``resnet18`` and ``mobilenet_v3``. Input size is a model
setting (416 px for Lite0, 480 for the ResNets, 320 for MobileNet), because torchvision's
800 px default is far too slow on the CPUs this runs on.

Weights: Lite0 is pretrained unless ``pretrained=False`` (weights from the installed wheel, or
``backbone_weights``: a timm or lukemelas state_dict); the torchvision backbones start from
random init unless ``backbone_weights`` names a local torchvision ImageNet state_dict for the
classification body. Pretrained bodies get frozen batch norm and their lowest stages frozen
(``trainable_backbone_layers``). Anchors (sizes per level, aspect ratios h/w) are settings so
that training can fit them to the store's boxes (``anchors.py``). ``num_classes`` includes the
background (torchvision's rule): it is ``1 + len(store classes)``.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torchvision.models import mobilenet_v3_large, resnet18, resnet50
from torchvision.models.detection import FCOS, FasterRCNN, RetinaNet
from torchvision.models.detection.anchor_utils import AnchorGenerator, DefaultBoxGenerator
from torchvision.models.detection.backbone_utils import _mobilenet_extractor, _resnet_fpn_extractor
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import RegionProposalNetwork
from torchvision.models.detection.ssd import SSD
from torchvision.models.detection.ssdlite import SSDLiteHead
from torchvision.models.detection.ssdlite import _mobilenet_extractor as _ssdlite_extractor
from torchvision.ops import FrozenBatchNorm2d, MultiScaleRoIAlign
from torchvision.ops.feature_pyramid_network import LastLevelP6P7

from inference.detection.backbones import (
    LITE_BACKBONES,
    LiteFPN,
    freeze_stride_groups,
    lite_body,
    read_state,
    sha256_file,
)
from inference.detection.context import ContextEncoder, ContextRoIHeads, ContextTwoMLPHead
from inference.detection.errors import BadWeights, DetectorError
from inference.detection.mask_head import MaskRoIHeads, mask_parts

ARCHS = ("baseline", "context", "retinanet", "ssdlite", "fcos")
TWO_STAGE = ("baseline", "context")
DEFAULT_BACKBONE = "efficientnet_lite0"
BACKBONES = ("efficientnet_lite0", "resnet50", "resnet18", "mobilenet_v3")
DEFAULT_MIN_SIZE = {"efficientnet_lite0": 416, "resnet50": 480, "resnet18": 480,
                    "mobilenet_v3": 320}
# RPN proposals kept at test time (before / after NMS); the fast preset is for the live pipeline.
DEFAULT_PROPOSALS = {"efficientnet_lite0": (600, 300), "resnet50": (1000, 1000),
                     "resnet18": (1000, 1000), "mobilenet_v3": (150, 150)}
# Training-time RPN proposals (pre / post NMS) and sampled RoIs per image. Lite0's are the
# known-good CPU recipe (300 proposals, 128 RoIs); the others keep torchvision's.
TRAIN_SAMPLING = {"efficientnet_lite0": (600, 300, 128)}
TORCHVISION_SAMPLING = (2000, 2000, 512)
FPN_CHANNELS = {"efficientnet_lite0": 128}
FAST_PROPOSALS = (100, 50)
FAST_DETECTIONS = 50
# Two-stage anchors when none are fitted to the data: one size per FPN level, three shapes.
DEFAULT_ANCHOR_RATIOS = (0.5, 1.0, 2.0)


class _NoBackgroundLabel:
    """Sigmoid one-stage heads have a slot for label 0 too (torchvision counts the background
    in num_classes); it is never a target, so never report it."""

    def postprocess_detections(self, *args: Any, **kwargs: Any) -> list[dict[str, torch.Tensor]]:
        out = super().postprocess_detections(*args, **kwargs)  # type: ignore[misc]
        return [{k: v[d["labels"] > 0] for k, v in d.items()} for d in out]


class HazardRetinaNet(_NoBackgroundLabel, RetinaNet):
    """RetinaNet that never reports the background slot."""


class HazardFCOS(_NoBackgroundLabel, FCOS):
    """FCOS that never reports the background slot."""


def is_pretrained(backbone: str, backbone_weights: Path | None, pretrained: bool | None) -> bool:
    """Lite0 is pretrained by default (its weights are installed); the torchvision backbones
    only when a weights file is given."""
    if pretrained is not None:
        return bool(pretrained) or backbone_weights is not None
    return backbone in LITE_BACKBONES or backbone_weights is not None


def _classifier(backbone: str, frozen_bn: bool) -> nn.Module:
    if backbone in ("resnet50", "resnet18"):
        norm = FrozenBatchNorm2d if frozen_bn else nn.BatchNorm2d
        ctor = resnet50 if backbone == "resnet50" else resnet18
        return ctor(weights=None, norm_layer=norm)
    if backbone == "mobilenet_v3":
        norm = FrozenBatchNorm2d if frozen_bn else partial(nn.BatchNorm2d, eps=0.001, momentum=0.03)
        return mobilenet_v3_large(weights=None, norm_layer=norm)
    raise DetectorError(f"unknown backbone '{backbone}'; choose one of {', '.join(BACKBONES)}")


def load_backbone_weights(model: nn.Module, path: Path) -> None:
    """Load a local torchvision ImageNet state_dict; only the classifier head may be missing."""
    path = Path(path)
    state = read_state(path)
    try:
        result = model.load_state_dict(state, strict=False)
    except RuntimeError as e:
        raise BadWeights(f"{path}: does not fit {type(model).__name__}: {e}") from e
    head = ("fc.", "classifier.")
    missing = [k for k in result.missing_keys if not k.startswith(head)]
    unexpected = [k for k in result.unexpected_keys if not k.startswith(head)]
    if missing or unexpected:
        raise BadWeights(
            f"{path}: does not fit {type(model).__name__}: missing {missing[:5]}"
            f" unexpected {unexpected[:5]}"
        )


def _trainable(backbone: str, pretrained: bool, trainable: int | None) -> int:
    top = 6 if backbone == "mobilenet_v3" else 5
    value = (3 if pretrained else top) if trainable is None else trainable
    if not 0 <= value <= top:
        raise DetectorError(f"trainable_backbone_layers must be in 0..{top}, got {value}")
    return value


def _fpn_backbone(backbone: str, body: nn.Module, trainable: int, one_stage: bool) -> nn.Module:
    if backbone in LITE_BACKBONES:
        freeze_stride_groups(body, trainable)
        return LiteFPN(body, FPN_CHANNELS[backbone], one_stage=one_stage)
    if backbone.startswith("resnet"):
        if one_stage:
            c5 = 2048 if backbone == "resnet50" else 512
            return _resnet_fpn_extractor(
                body, trainable, returned_layers=[2, 3, 4], extra_blocks=LastLevelP6P7(c5, 256)
            )
        return _resnet_fpn_extractor(body, trainable)
    return _mobilenet_extractor(body, True, trainable)


def _levels(backbone: str, one_stage: bool) -> int:
    if backbone == "mobilenet_v3":
        return 3
    if backbone in LITE_BACKBONES:
        return 5 if one_stage else 4
    return 5


def _first_stride(backbone: str, one_stage: bool) -> int:
    if backbone == "mobilenet_v3":
        return 16
    if backbone in LITE_BACKBONES:
        return 8
    return 8 if one_stage else 4


def default_anchor_sizes(backbone: str) -> tuple[int, ...]:
    """One anchor size per two-stage FPN level (torchvision's 32, 64, ... from the first)."""
    return tuple(32 * 2**i for i in range(_levels(backbone, one_stage=False)))


def _two_stage_anchors(backbone: str, sizes: Any, ratios: Any) -> AnchorGenerator | None:
    if sizes is None and ratios is None and backbone not in ("mobilenet_v3", *LITE_BACKBONES):
        return None  # torchvision's own default for the ResNet FPN
    levels = _levels(backbone, one_stage=False)
    if sizes is None:
        sizes = (32, 64, 128, 256, 512) if backbone == "mobilenet_v3" else \
            default_anchor_sizes(backbone)
    sizes = [tuple(s) if isinstance(s, list | tuple) else (s,) for s in sizes]
    if backbone == "mobilenet_v3" and len(sizes) != levels:
        sizes = [tuple(x for s in sizes for x in s)] * levels  # every size on every level
    if len(sizes) != levels:
        raise DetectorError(f"anchor_sizes needs one entry per FPN level ({levels}), got"
                            f" {len(sizes)}")
    ratios = tuple(float(r) for r in (ratios or DEFAULT_ANCHOR_RATIOS))
    if any(not r > 0 for r in ratios):
        raise DetectorError(f"anchor aspect ratios must be positive, got {ratios}")
    return AnchorGenerator(tuple(tuple(int(round(x)) for x in s) for s in sizes),
                           (ratios,) * levels)


def _body(backbone: str, pretrained: bool, backbone_weights: Path | None,
          load_weights: bool) -> tuple[nn.Module, str | None]:
    if backbone in LITE_BACKBONES:
        body, digest = lite_body(backbone, backbone_weights, pretrained and load_weights)
        if pretrained and not load_weights:  # rebuilt from a checkpoint: same frozen BN
            from timm.layers import freeze_batch_norm_2d

            body = freeze_batch_norm_2d(body)
        return body, digest
    body = _classifier(backbone, frozen_bn=pretrained)
    digest = None
    if backbone_weights is not None and load_weights:
        load_backbone_weights(body, Path(backbone_weights))
        digest = sha256_file(Path(backbone_weights))
    return body, digest


def build_detector(
    *,
    arch: str,
    backbone: str = DEFAULT_BACKBONE,
    num_classes: int,
    min_size: int | None = None,
    max_size: int | None = None,
    backbone_weights: Path | None = None,
    pretrained: bool | None = None,
    load_weights: bool = True,
    trainable_backbone_layers: int | None = None,
    box_detections_per_img: int = 100,
    box_score_thresh: float = 0.05,
    box_nms_thresh: float = 0.5,
    rpn_pre_nms_top_n_test: int | None = None,
    rpn_post_nms_top_n_test: int | None = None,
    rpn_pre_nms_top_n_train: int | None = None,
    rpn_post_nms_top_n_train: int | None = None,
    rpn_batch_size_per_image: int = 256,
    box_batch_size_per_image: int | None = None,
    representation_size: int = 1024,
    roi_sampling_ratio: int = 2,
    context_level: str | None = None,
    context_dilations: tuple[int, int] = (1, 2),
    anchor_sizes: Any = None,
    anchor_ratios: Any = None,
    fast: bool = False,
    masks: bool = False,
) -> nn.Module:
    """One detector. ``pretrained`` (default: Lite0 yes, others only with ``backbone_weights``)
    loads ImageNet weights into the body unless ``load_weights`` is False (a checkpoint's
    state_dict replaces them; the frozen batch norm and frozen stages are the same).

    ``fast`` is the live-pipeline preset: fewer proposals and detections.
    ``roi_sampling_ratio`` is RoIAlign's samples per bin side (torchvision's 2): on a CPU its
    backward pass is the single largest cost of a training step, and 1 quarters it.
    ``anchor_sizes``: one size (or tuple of sizes) per FPN level; ``anchor_ratios``: h/w.
    ``masks`` adds torchvision's Mask R-CNN head to a two-stage arch (``mask_head.py``).
    The digest of the weights file read is ``model.backbone_sha256`` (None: random init).
    """
    if arch not in ARCHS:
        raise DetectorError(f"unknown arch '{arch}'; choose one of {', '.join(ARCHS)}")
    if backbone not in BACKBONES:
        raise DetectorError(f"unknown backbone '{backbone}'; choose one of {', '.join(BACKBONES)}")
    if num_classes < 2:
        raise DetectorError(f"num_classes counts the background, so it must be >= 2, got {num_classes}")
    if masks and arch not in TWO_STAGE:
        raise DetectorError(f"masks need a two-stage arch ({', '.join(TWO_STAGE)}), not '{arch}'")
    min_size = int(min_size or DEFAULT_MIN_SIZE[backbone])
    max_size = int(max_size or round(min_size * 5 / 3))
    pretrained = is_pretrained(backbone, backbone_weights, pretrained)
    if pretrained and backbone not in LITE_BACKBONES and backbone_weights is None and load_weights:
        raise DetectorError(f"backbone '{backbone}' has no installed ImageNet weights: pass"
                            " backbone_weights (a local torchvision state_dict)")
    body, digest = _body(backbone, pretrained, backbone_weights, load_weights)
    trainable = _trainable(backbone, pretrained, trainable_backbone_layers)
    pre, post = DEFAULT_PROPOSALS[backbone]
    if fast:
        pre, post = FAST_PROPOSALS
        box_detections_per_img = min(box_detections_per_img, FAST_DETECTIONS)
    pre = rpn_pre_nms_top_n_test or pre
    post = rpn_post_nms_top_n_test or post
    sample = TRAIN_SAMPLING.get(backbone, TORCHVISION_SAMPLING)
    common: dict[str, Any] = {"min_size": min_size, "max_size": max_size}
    model = _assemble(arch, backbone, body, trainable, num_classes, locals())
    if backbone == "mobilenet_v3":
        # Depthwise convs: PyTorch's CPU weight gradient is 10-40x faster channels_last.
        model.backbone.to(memory_format=torch.channels_last)
    setattr(model, "backbone_sha256", digest)  # noqa: B010 - mypy: Module attributes are tensors
    return model


def _assemble(arch: str, backbone: str, body: nn.Module, trainable: int, num_classes: int,
              o: dict[str, Any]) -> nn.Module:
    """Put the parts together; ``o`` holds build_detector's resolved settings."""
    common, sample = o["common"], o["sample"]
    if arch in TWO_STAGE:
        fpn = _fpn_backbone(backbone, body, trainable, one_stage=False)
        anchors = _two_stage_anchors(backbone, o["anchor_sizes"], o["anchor_ratios"])
        resolution = 7
        rep = o["representation_size"]
        model = FasterRCNN(
            fpn,
            box_head=TwoMLPHead(_channels(fpn) * resolution**2, rep),
            box_predictor=FastRCNNPredictor(rep, num_classes),
            rpn_anchor_generator=anchors,
            # torchvision's default pool (levels that exist are used), with our sampling ratio.
            box_roi_pool=MultiScaleRoIAlign(["0", "1", "2", "3"], 7, o["roi_sampling_ratio"]),
            rpn_pre_nms_top_n_test=o["pre"],
            rpn_post_nms_top_n_test=o["post"],
            rpn_pre_nms_top_n_train=o["rpn_pre_nms_top_n_train"] or sample[0],
            rpn_post_nms_top_n_train=o["rpn_post_nms_top_n_train"] or sample[1],
            rpn_batch_size_per_image=o["rpn_batch_size_per_image"],
            box_batch_size_per_image=o["box_batch_size_per_image"] or sample[2],
            box_detections_per_img=o["box_detections_per_img"],
            box_score_thresh=o["box_score_thresh"],
            box_nms_thresh=o["box_nms_thresh"],
            **common,
        )
        mask = (mask_parts(_channels(fpn), num_classes, o["roi_sampling_ratio"])
                if o["masks"] else (None, None, None))
        if arch == "context":
            level = o["context_level"] or ("2" if backbone in LITE_BACKBONES else "pool")
            model.roi_heads = _context_heads(
                model.roi_heads, _channels(fpn), level, o["context_dilations"], mask
            )
        elif o["masks"]:
            model.roi_heads = _heads_like(model.roi_heads, MaskRoIHeads, model.roi_heads.box_head,
                                          mask)
        return model

    one_stage: dict[str, Any] = {
        "score_thresh": o["box_score_thresh"],
        "nms_thresh": o["box_nms_thresh"],
        "detections_per_img": o["box_detections_per_img"],
        **common,
    }
    min_size = common["min_size"]
    if arch == "ssdlite":
        bn = partial(nn.BatchNorm2d, eps=0.001, momentum=0.03)
        if backbone == "mobilenet_v3":
            feats = _ssdlite_extractor(body, trainable, bn)
            levels = 6
        else:
            feats = _fpn_backbone(backbone, body, trainable, one_stage=True)
            levels = 5
        size = (min_size, min_size)
        boxes = DefaultBoxGenerator([[2, 3] for _ in range(levels)], min_ratio=0.2, max_ratio=0.95)
        with torch.no_grad():
            was = feats.training
            feats.eval()
            out = feats(torch.zeros(1, 3, *size))
            feats.train(was)
        channels = [o.shape[1] for o in out.values()]
        head = SSDLiteHead(channels, boxes.num_anchors_per_location(), num_classes, bn)
        ssd_opts = {k: v for k, v in one_stage.items() if k not in common}
        # Lite's ImageNet weights expect ImageNet normalisation; MobileNet's SSDlite, [-1, 1].
        norm = ({"image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5]}
                if backbone == "mobilenet_v3" else {})
        return SSD(feats, boxes, size, num_classes, head=head, topk_candidates=300, **norm,
                   **ssd_opts)
    fpn = _fpn_backbone(backbone, body, trainable, one_stage=True)
    levels = _levels(backbone, one_stage=True)
    stride = _first_stride(backbone, one_stage=True)
    if arch == "retinanet":
        sizes = tuple(
            (x, int(x * 2 ** (1 / 3)), int(x * 2 ** (2 / 3)))
            for x in (4 * stride * 2**i for i in range(levels))
        )
        ratios = tuple(float(r) for r in (o["anchor_ratios"] or DEFAULT_ANCHOR_RATIOS))
        gen = AnchorGenerator(sizes, (ratios,) * levels)
        return HazardRetinaNet(fpn, num_classes, anchor_generator=gen, **one_stage)
    gen = AnchorGenerator(tuple((stride * 2**i,) for i in range(levels)), ((1.0,),) * levels)
    return HazardFCOS(fpn, num_classes, anchor_generator=gen, **one_stage)


def _channels(fpn: nn.Module) -> int:
    """The feature channels of an FPN body (torchvision's BackboneWithFPN or LiteFPN)."""
    value: Any = fpn.out_channels
    return int(value)


def _heads_like(old: RoIHeads, cls: type[MaskRoIHeads], box_head: nn.Module, mask: tuple,
                **extra: Any) -> MaskRoIHeads:
    """RoI heads of class ``cls`` with ``old``'s settings, ``box_head`` and the mask parts
    (pool, head, predictor; all None: no mask head)."""
    return cls(
        old.box_roi_pool,
        box_head,
        old.box_predictor,
        old.proposal_matcher.high_threshold,
        old.proposal_matcher.low_threshold,
        old.fg_bg_sampler.batch_size_per_image,
        old.fg_bg_sampler.positive_fraction,
        old.box_coder.weights,
        old.score_thresh,
        old.nms_thresh,
        old.detections_per_img,
        mask_roi_pool=mask[0],
        mask_head=mask[1],
        mask_predictor=mask[2],
        **extra,
    )


def _context_heads(
    old: RoIHeads, channels: int, level: str, dilations: tuple[int, int],
    mask: tuple = (None, None, None),
) -> MaskRoIHeads:
    """Swap torchvision's RoIHeads for the context-aware one, keeping every other setting."""
    resolution = old.box_roi_pool.output_size[0]
    rep = old.box_head.fc7.out_features
    return _heads_like(
        old, ContextRoIHeads, ContextTwoMLPHead(channels, resolution, rep), mask,
        context_encoder=ContextEncoder(channels, channels, dilations=dilations),
        context_level=level,
    )


BUILD_KEYS = (
    "arch", "backbone", "num_classes", "min_size", "max_size", "trainable_backbone_layers",
    "pretrained", "anchor_sizes", "anchor_ratios",
    "box_detections_per_img", "box_score_thresh", "box_nms_thresh", "rpn_pre_nms_top_n_test",
    "rpn_post_nms_top_n_test", "rpn_pre_nms_top_n_train", "rpn_post_nms_top_n_train",
    "rpn_batch_size_per_image", "box_batch_size_per_image", "representation_size",
    "roi_sampling_ratio", "context_level", "context_dilations", "fast", "masks",
)


def build_from_config(config: dict, **overrides: Any) -> nn.Module:
    """Rebuild a detector from a checkpoint's saved build settings (no backbone weights are
    read: the checkpoint's state_dict replaces them). A checkpoint without ``pretrained`` is
    from before Lite0: its body was pretrained only if it was built with a weights file, which
    such checkpoints did not record, so random init (trainable batch norm) is assumed."""
    kwargs = {k: config[k] for k in BUILD_KEYS if k in config}
    kwargs.setdefault("pretrained", config.get("pretrained", False))
    kwargs.update(overrides)
    kwargs.setdefault("load_weights", False)
    if "context_dilations" in kwargs:
        kwargs["context_dilations"] = tuple(kwargs["context_dilations"])
    return build_detector(**kwargs)


def set_inference_options(
    model: nn.Module,
    *,
    score_thresh: float | None = None,
    nms_thresh: float | None = None,
    proposals: int | None = None,
    detections: int | None = None,
) -> None:
    """Change thresholds and proposal counts of a built model in place (detect-time settings).

    A two-stage model keeps them on its RoI heads (and the proposal counts on its RPN); a
    one-stage model (RetinaNet, FCOS) on itself, and has no proposals to count."""
    heads = getattr(model, "roi_heads", None)
    target = heads if heads is not None else model
    for name, value in (("score_thresh", score_thresh), ("nms_thresh", nms_thresh),
                        ("detections_per_img", detections)):
        if value is not None:
            setattr(target, name, value)
    if heads is not None and proposals is not None:
        rpn: RegionProposalNetwork = model.rpn
        rpn._pre_nms_top_n["testing"] = max(proposals, 1)
        rpn._post_nms_top_n["testing"] = max(proposals, 1)
