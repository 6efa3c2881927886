"""The instance-mask head of the two-stage detectors, and RoI heads that learn it from a mix of
images with masks and images with boxes only.

The parts are torchvision's Mask R-CNN parts (``MultiScaleRoIAlign`` 14x14 mask pool,
``MaskRCNNHeads`` four 3x3 convs with group norm, ``MaskRCNNPredictor`` a 2x up-convolution to 28x28 logits per
class) at the FPN's channel width. torchvision's ``maskrcnn_loss`` assumes every target has a
mask for every instance; here a target may carry ``has_mask`` (N,) bool next to ``masks``
(N, H, W) uint8, and a positive proposal matched to an instance without a mask gets no mask
loss (a target without ``masks`` has none at all). When no sampled positive has a mask the mask
loss is an exact zero that still reaches the head's parameters (so DDP sees them used).

``MaskRoIHeads`` extends torchvision's ``RoIHeads`` in one place each: the box stage is
``box_features`` (the context arm overrides only that, inference/detection/context.py), the
mask stage is ``mask_forward``. Predictions are torchvision's (``masks`` (N, 1, H, W)
probabilities pasted into the image by the transform); ``rle_masks`` turns them into the
stored RLE form (labeling.masks).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.roi_heads import (
    RoIHeads,
    fastrcnn_loss,
    maskrcnn_inference,
    project_masks_on_boxes,
)
from torchvision.ops import MultiScaleRoIAlign

from labeling.masks import Mask, from_bitmap

MASK_THRESHOLD = 0.5
MASK_POOL = 14
MASK_LAYERS = 4
MASK_GROUPS = 32


def _group_norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(MASK_GROUPS, channels), channels)


def mask_parts(channels: int, num_classes: int, sampling_ratio: int,
               levels: tuple[str, ...] = ("0", "1", "2", "3")
               ) -> tuple[MultiScaleRoIAlign, MaskRCNNHeads, MaskRCNNPredictor]:
    """torchvision's Mask R-CNN pool, head and predictor at the FPN's width ``channels``.

    The head's convs get group norm (Detectron's GN mask head): the Lite0 FPN's finest level
    has a feature scale near 10, which made the plain head's first logits ~50 (a first mask
    loss of ~50); the predictor's last conv starts near zero (std 0.001, Detectron's init), so
    the first mask loss is ~log 2."""
    pool = MultiScaleRoIAlign(list(levels), MASK_POOL, sampling_ratio)
    head = MaskRCNNHeads(channels, [channels] * MASK_LAYERS, 1, norm_layer=_group_norm)
    predictor = MaskRCNNPredictor(channels, channels, num_classes)
    nn.init.normal_(predictor.mask_fcn_logits.weight, std=0.001)
    nn.init.zeros_(predictor.mask_fcn_logits.bias)
    return pool, head, predictor


def target_has_mask(target: dict[str, Tensor]) -> Tensor:
    """(N,) bool: which instances of a target carry a mask (all when ``masks`` has no
    ``has_mask`` beside it: torchvision's convention; none without ``masks``)."""
    n = len(target["labels"])
    device = target["labels"].device
    if "masks" not in target:
        return torch.zeros(n, dtype=torch.bool, device=device)
    if "has_mask" not in target:
        return torch.ones(n, dtype=torch.bool, device=device)
    return target["has_mask"].to(device=device, dtype=torch.bool)


def partial_mask_loss(mask_logits: Tensor, proposals: list[Tensor], targets: list[dict[str, Tensor]],
                      matched_idxs: list[Tensor]) -> Tensor:
    """torchvision's mask loss (per-pixel BCE of the matched GT's class channel against its mask
    cropped to the proposal) over the proposals given; they are all positives matched to an
    instance with a mask (``MaskRoIHeads.mask_forward`` picks them). Zero when there are none."""
    size = mask_logits.shape[-1]
    labels = [t["labels"][i] for t, i in zip(targets, matched_idxs, strict=True)]
    crops = [project_masks_on_boxes(t["masks"], p, i, size)
             for t, p, i in zip(targets, proposals, matched_idxs, strict=True)
             if len(p) and "masks" in t]
    if not crops:
        return mask_logits.sum() * 0
    label = torch.cat(labels, dim=0)
    mask_targets = torch.cat(crops, dim=0)
    picked = mask_logits[torch.arange(label.shape[0], device=label.device), label]
    return F.binary_cross_entropy_with_logits(picked, mask_targets)


class MaskRoIHeads(RoIHeads):
    """torchvision's RoIHeads with the box stage as one overridable step and a mask stage that
    learns only from instances with a mask. Without mask parts it is a box-only RoIHeads."""

    def check_targets(self, targets: list[dict[str, Tensor]] | None) -> None:
        """Boxes and labels are required; masks are optional (per target and per instance)."""
        if targets is None:
            raise ValueError("targets should not be None")
        if not all("boxes" in t and "labels" in t for t in targets):
            raise ValueError("every target needs 'boxes' and 'labels'")

    def box_features(self, features: dict[str, Tensor], proposals: list[Tensor],
                     image_shapes: list[tuple[int, int]]) -> Tensor:
        """RoI features for the box predictor (torchvision's pool then head)."""
        return self.box_head(self.box_roi_pool(features, proposals, image_shapes))

    def forward(
        self,
        features: dict[str, Tensor],
        proposals: list[Tensor],
        image_shapes: list[tuple[int, int]],
        targets: list[dict[str, Tensor]] | None = None,
    ) -> tuple[list[dict[str, Tensor]], dict[str, Tensor]]:
        matched_idxs: list[Tensor] | None = None
        labels: list[Tensor] | None = None
        regression_targets: list[Tensor] | None = None
        if self.training:
            if targets is None:
                raise ValueError("targets are required in training mode")
            proposals, matched_idxs, labels, regression_targets = self.select_training_samples(
                proposals, targets)
        class_logits, box_regression = self.box_predictor(
            self.box_features(features, proposals, image_shapes))

        result: list[dict[str, Tensor]] = []
        losses: dict[str, Tensor] = {}
        if self.training:
            assert labels is not None and regression_targets is not None
            loss_classifier, loss_box_reg = fastrcnn_loss(
                class_logits, box_regression, labels, regression_targets)
            losses = {"loss_classifier": loss_classifier, "loss_box_reg": loss_box_reg}
        else:
            boxes, scores, pred_labels = self.postprocess_detections(
                class_logits, box_regression, proposals, image_shapes)
            for b, s, lab in zip(boxes, scores, pred_labels, strict=True):
                result.append({"boxes": b, "labels": lab, "scores": s})
        if self.has_mask():
            losses.update(self.mask_forward(features, proposals, image_shapes, result,
                                            targets, matched_idxs, labels))
        return result, losses

    def mask_forward(
        self,
        features: dict[str, Tensor],
        proposals: list[Tensor],
        image_shapes: list[tuple[int, int]],
        result: list[dict[str, Tensor]],
        targets: list[dict[str, Tensor]] | None,
        matched_idxs: list[Tensor] | None,
        labels: list[Tensor] | None,
    ) -> dict[str, Tensor]:
        """Training: ``loss_mask`` over the positives matched to an instance with a mask.
        Inference: each result gains ``masks`` (N, 1, 28, 28) probabilities of its class."""
        if not self.training:
            boxes = [r["boxes"] for r in result]
            logits = self.mask_predictor(self.mask_head(
                self.mask_roi_pool(features, boxes, image_shapes)))
            for prob, r in zip(maskrcnn_inference(logits, [r["labels"] for r in result]),
                               result, strict=True):
                r["masks"] = prob
            return {}
        assert targets is not None and matched_idxs is not None and labels is not None
        picked, picked_idxs = [], []
        for props, lab, idxs, t in zip(proposals, labels, matched_idxs, targets, strict=True):
            has = target_has_mask(t)
            pos = lab > 0
            if len(has):
                pos = pos & has[idxs]
            else:
                pos = torch.zeros_like(pos)
            keep = torch.where(pos)[0]
            picked.append(props[keep])
            picked_idxs.append(idxs[keep])
        logits = self.mask_predictor(self.mask_head(
            self.mask_roi_pool(features, picked, image_shapes)))
        return {"loss_mask": partial_mask_loss(logits, picked, targets, picked_idxs)}


def has_mask_head(model: Any) -> bool:
    """Whether a (two-stage) detector predicts masks."""
    heads = getattr(model, "roi_heads", None)
    return isinstance(heads, RoIHeads) and bool(heads.has_mask())


def rle_masks(masks: Tensor, threshold: float = MASK_THRESHOLD) -> list[Mask]:
    """(N, 1, H, W) pasted probabilities -> N stored RLE masks of the image size."""
    bitmaps = (masks.detach()[:, 0] > threshold).cpu().numpy()
    return [from_bitmap(np.asarray(b)) for b in bitmaps]
