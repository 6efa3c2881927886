"""What each phase of context-aware fine-tuning trains, and which parameters stay frozen.

The phases follow Jia et al., "Context-Aware Multi-Level Information Fusion": 1 trains the
whole detector; 2 trains the context encoder on its own copy of the backbone for the
image-level task (multi-label class presence, BCE) and is copied back; 3 trains the context
encoder and the FC layers that read it, with backbone and RPN frozen. Layers the builder froze
(``trainable_backbone_layers``, recorded as ``model._hazardnav_frozen``) stay frozen in every
phase. ``train.py`` runs the phases; this module only decides what they update.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from inference.detection.context import ContextEncoder, ContextRoIHeads, context_parameters
from inference.detection.errors import DetectorError

FROZEN_ATTR = "_hazardnav_frozen"


def check_phases(phases: Sequence[int], arch: str) -> None:
    """Refuse unknown phases, and phases 2/3 on a model without the context encoder."""
    for p in phases:
        if p not in (1, 2, 3):
            raise DetectorError(f"unknown phase {p}; phases are 1, 2, 3")
        if p in (2, 3) and arch != "context":
            raise DetectorError(f"phase {p} trains the context encoder: it needs arch 'context'")


def context_heads(model: nn.Module) -> ContextRoIHeads:
    """The model's context-aware RoI heads (phases 2 and 3 need them)."""
    heads = model.roi_heads
    if not isinstance(heads, ContextRoIHeads):
        raise DetectorError("phases 2 and 3 need the context architecture")
    return heads


def record_frozen(model: nn.Module) -> None:
    """Remember which parameters the builder froze (once: a resumed run keeps the record)."""
    if not hasattr(model, FROZEN_ATTR):
        setattr(model, FROZEN_ATTR,
                {n for n, p in model.named_parameters() if not p.requires_grad})


def _keep_frozen(named: Iterable[tuple[str, nn.Parameter]], frozen: set[str],
                 prefix: str = "") -> None:
    """Apply the builder's frozen set to ``named`` parameters (names under ``prefix``)."""
    for n, p in named:
        p.requires_grad_(f"{prefix}{n}" not in frozen)


class ContextClassifier(nn.Module):
    """Phase 2: backbone copy -> context encoder -> class-presence logits."""

    def __init__(self, model: nn.Module, num_classes: int) -> None:
        super().__init__()
        heads = context_heads(model)
        self.backbone = copy.deepcopy(model.get_submodule("backbone"))
        self.encoder: ContextEncoder = copy.deepcopy(heads.context_encoder)
        self.level = heads.context_level
        self.transform = model.get_submodule("transform")
        self.classify = nn.Linear(self.encoder.out_channels, num_classes)

    def forward(self, images: list[torch.Tensor],
                targets: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        batch, _ = self.transform(images, None)
        feats = self.backbone(batch.tensors)
        logits = self.classify(self.encoder(feats[self.level]))
        present = torch.zeros_like(logits)
        for i, t in enumerate(targets):
            present[i, t["labels"]] = 1.0
        return {"loss_presence": F.binary_cross_entropy_with_logits(logits, present)}


def phase_module(model: nn.Module, phase: int, num_classes: int) -> nn.Module:
    """What the phase's optimiser updates, with everything else frozen."""
    frozen: set[str] = getattr(model, FROZEN_ATTR, set())
    for p in model.parameters():
        p.requires_grad_(True)
    if phase == 1:
        _keep_frozen(model.named_parameters(), frozen)
        return model
    if phase == 2:
        module = ContextClassifier(model, num_classes)
        _keep_frozen(module.backbone.named_parameters(), frozen, prefix="backbone.")
        return module
    for p in model.parameters():
        p.requires_grad_(False)
    for p in context_parameters(model):
        p.requires_grad_(True)
    return model


def restore_trainable(model: nn.Module) -> None:
    """After training: everything trainable again but what the builder froze."""
    _keep_frozen(model.named_parameters(), getattr(model, FROZEN_ATTR, set()))


def set_train_mode(module: nn.Module, model: nn.Module, phase: int) -> None:
    """Train mode for the phase's module; in phase 3 the frozen parts keep their BN stats."""
    module.train()
    if phase == 3:
        model.get_submodule("backbone").eval()
        model.get_submodule("rpn").eval()
        model.get_submodule("roi_heads").train()
