"""Frozen batch norm folded into the convolution before it, for inference only.

Why: with a pretrained backbone the batch norm is frozen, so each norm is a fixed per-channel
scale and shift. On a CPU it is not free: `x * scale + shift` and the activation are separate
passes over every feature map (in one measurement about half of EfficientNet-Lite0's forward
time at 416 px, channels-last). Folding the scale and shift into the preceding convolution's
weights and bias computes the same function in one pass. Inference only: a model that trains
again keeps its separate norms (checkpoints are always written unfolded), and only the block
layouts named below are folded (timm's EfficientNet blocks), each pair by name, so a
convolution is never folded with a norm that does not directly follow it.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

# module class name -> (convolution, the frozen norm that directly follows it) in its forward
PAIRS: dict[str, tuple[tuple[str, str], ...]] = {
    "EfficientNetFeatures": (("conv_stem", "bn1"),),
    "EfficientNet": (("conv_stem", "bn1"), ("conv_head", "bn2")),
    "InvertedResidual": (("conv_pw", "bn1"), ("conv_dw", "bn2"), ("conv_pwl", "bn3")),
    "DepthwiseSeparableConv": (("conv_dw", "bn1"), ("conv_pw", "bn2")),
}
FROZEN_NORMS = ("FrozenBatchNormAct2d",)


class NormActivation(nn.Module):
    """What is left of a folded norm: its dropout (identity at eval) and its activation."""

    def __init__(self, norm: Any) -> None:  # timm's FrozenBatchNormAct2d (timm is untyped)
        super().__init__()
        self.drop = norm.drop
        self.act = norm.act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.drop(x))


def _pair(size: tuple[int, ...]) -> tuple[int, int]:
    a, b = size  # Conv2d keeps its sizes as 2-tuples
    return a, b


def _folded(conv: nn.Conv2d, norm: Any) -> nn.Conv2d:
    """``conv`` followed by the frozen ``norm`` as one convolution (with a bias)."""
    with torch.no_grad():
        scale = norm.weight * (norm.running_var + norm.eps).rsqrt()
        bias = norm.bias - norm.running_mean * scale
        if conv.bias is not None:
            bias = bias + conv.bias * scale
        padding = conv.padding if isinstance(conv.padding, str) else _pair(conv.padding)
        out = nn.Conv2d(conv.in_channels, conv.out_channels, _pair(conv.kernel_size),
                        _pair(conv.stride), padding, _pair(conv.dilation), conv.groups,
                        bias=True, padding_mode=conv.padding_mode)
        assert out.bias is not None
        out.weight.copy_(conv.weight * scale.reshape(-1, 1, 1, 1))
        out.bias.copy_(bias)
    channels_last = conv.weight.is_contiguous(memory_format=torch.channels_last)
    out = out.to(device=conv.weight.device, dtype=conv.weight.dtype)
    if channels_last:
        out = out.to(memory_format=torch.channels_last)
    return out.requires_grad_(False)


def fold_frozen_batchnorm(model: nn.Module) -> int:
    """Fold every frozen norm of the known block layouts into its convolution, in place;
    returns how many were folded (0 for backbones without frozen norms: nothing changes)."""
    n = 0
    for module in list(model.modules()):
        for conv_name, norm_name in PAIRS.get(type(module).__name__, ()):
            conv, norm = getattr(module, conv_name, None), getattr(module, norm_name, None)
            if type(conv) is not nn.Conv2d or norm is None \
                    or type(norm).__name__ not in FROZEN_NORMS:
                continue
            setattr(module, conv_name, _folded(conv, norm))
            setattr(module, norm_name, NormActivation(norm))
            n += 1
    return n
