"""The image-level context encoding module of Jia et al. (context-aware Faster R-CNN) and the RoI heads that use it.

The paper concatenates a 7x7 broadcast of the image's context vector with every proposal's 7x7
RoI feature and feeds that to the box head's first FC layer (fc6). The context half of that
input is identical for every proposal of an image, so its product with fc6 is computed once per
image here and added to the RoI half's product: numerically the paper's concatenation, at almost
no per-proposal cost (``ContextTwoMLPHead.fc6_weight`` is the concatenated layer's weight).

Deviation, stated: torchvision's FPN gives 256-channel RoI features, not 512, so the 512-d
context vector goes through a 1x1 projection (a Linear on the pooled vector) to the RoI channel
count before the concatenation; with 512-channel RoI features the projection is the identity.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from inference.detection.mask_head import MaskRoIHeads


def _int_padding(conv: nn.Conv2d) -> tuple[int, ...]:
    """The branch's padding in pixels (the branches are built with numbers, never "same")."""
    assert not isinstance(conv.padding, str)
    return conv.padding


class ContextEncoder(nn.Module):
    """Two parallel dilated 3x3 convs (512 filters each) fused by sum, then global avg pooling.

    Sits on one coarse backbone level so its cost is small next to the detector's.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        filters: int = 512,
        dilations: tuple[int, int] = (1, 2),
    ) -> None:
        super().__init__()
        self.branches = nn.ModuleList(
            nn.Conv2d(in_channels, filters, 3, padding=d, dilation=d) for d in dilations
        )
        self.project = nn.Identity() if filters == out_channels else nn.Linear(filters, out_channels)
        self.filters = filters
        self.out_channels = out_channels

    def convs(self) -> list[nn.Conv2d]:
        """The dilated branches, typed (a ModuleList only knows they are modules)."""
        return [b for b in self.branches if isinstance(b, nn.Conv2d)]

    def fused_weight(self) -> tuple[Tensor, Tensor]:
        """Both branches' weights side by side (filters, 2*C_in*9) and their summed bias.

        The sum of two convs is one GEMM over the two stacked im2col matrices; on CPU this is
        faster than two convolutions (PyTorch runs dilated convs on a slow path there).
        Cached while no gradient is needed and the weights are unchanged.
        """
        convs = self.convs()

        def build() -> tuple[Tensor, Tensor]:
            w = torch.cat([b.weight.flatten(1) for b in convs], dim=1)
            biases = [b.bias for b in convs if b.bias is not None]
            return w, functools.reduce(torch.add, biases)

        if torch.is_grad_enabled():
            return build()
        key = tuple((b.weight.data_ptr(), b.weight._version, b.bias._version, b.weight.dtype,
                     b.weight.device) for b in convs if b.bias is not None)
        cached = getattr(self, "_fused_cache", None)
        if cached is None or cached[0] != key:
            with torch.no_grad():
                w, bias = build()
            cached = (key, w.contiguous(), bias)
            self._fused_cache = cached
        return cached[1], cached[2]

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, H, W) feature map -> (B, out_channels) context vector.

        Equals ``relu(sum(branch(x) for branch in branches))`` averaged over space (tested).
        """
        b, _, h, w = x.shape
        cols = torch.cat(
            [F.unfold(x, br.kernel_size, dilation=br.dilation, padding=_int_padding(br))
             for br in self.convs()],
            dim=1,
        )
        weight, bias = self.fused_weight()
        fused = F.relu(weight @ cols + bias[:, None])  # (B, filters, H*W)
        pooled = fused.mean(dim=2)
        return self.project(pooled)


class ContextTwoMLPHead(nn.Module):
    """torchvision's TwoMLPHead with fc6 taking [RoI feature ; broadcast context] (2C x 7 x 7).

    fc6 is held as two halves: ``fc6_roi`` (with the bias) for the RoI channels and ``fc6_ctx``
    for the context channels. Because the context is spatially constant, fc6_ctx's weight summed
    over the 7x7 positions times the context vector equals fc6_ctx applied to the broadcast map.
    """

    def __init__(self, in_channels: int, resolution: int, representation_size: int) -> None:
        super().__init__()
        n = in_channels * resolution * resolution
        self.in_channels = in_channels
        self.resolution = resolution
        self.fc6_roi = nn.Linear(n, representation_size)
        self.fc6_ctx = nn.Linear(n, representation_size, bias=False)
        self.fc7 = nn.Linear(representation_size, representation_size)

    @property
    def fc6_weight(self) -> Tensor:
        """The concatenated fc6 weight (rep, 2*C*7*7), RoI channels first: the paper's layer."""
        return torch.cat([self.fc6_roi.weight, self.fc6_ctx.weight], dim=1)

    def summed_context_weight(self) -> Tensor:
        """fc6_ctx's weight summed over the 7x7 positions, (C, rep).

        Cached while the weight is unchanged and no gradient is needed (inference): the sum is
        the only context cost that would otherwise be paid on every forward.
        """
        weight = self.fc6_ctx.weight
        if torch.is_grad_enabled():
            rep = weight.shape[0]
            return weight.view(rep, self.in_channels, -1).sum(dim=2).t()
        key = (weight.data_ptr(), weight._version, weight.device, weight.dtype)
        cached = getattr(self, "_summed_cache", None)
        if cached is None or cached[0] != key:
            with torch.no_grad():
                rep = weight.shape[0]
                summed = weight.view(rep, self.in_channels, -1).sum(dim=2).t().contiguous()
            cached = (key, summed)
            self._summed_cache = cached
        return cached[1]

    def context_term(self, context: Tensor) -> Tensor:
        """(B, C) context vectors -> (B, rep): fc6's response to each image's broadcast context."""
        return context @ self.summed_context_weight()

    def forward(self, x: Tensor, context: Tensor, counts: list[int]) -> Tensor:
        """x: (R, C, 7, 7) RoI features of all images; context: (B, C); counts: RoIs per image."""
        per_image = self.context_term(context)
        index = torch.repeat_interleave(
            torch.arange(len(counts), device=x.device), torch.as_tensor(counts, device=x.device)
        )
        h = F.relu(self.fc6_roi(x.flatten(start_dim=1)) + per_image[index])
        return F.relu(self.fc7(h))


class ContextRoIHeads(MaskRoIHeads):
    """RoI heads whose box head also sees the image-level context vector.

    The context is computed here from one backbone level, so it never enters the features dict
    the RPN iterates. Only the box stage differs from ``MaskRoIHeads``: a mask head, when the
    model has one, reads the RoI features alone (the context stays in the box head).
    """

    def __init__(
        self,
        *args,
        context_encoder: ContextEncoder,
        context_level: str,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.context_encoder = context_encoder
        self.context_level = context_level

    def image_context(self, features: Mapping[str, Tensor]) -> Tensor:
        return self.context_encoder(features[self.context_level])

    def box_features(self, features: dict[str, Tensor], proposals: list[Tensor],
                     image_shapes: list[tuple[int, int]]) -> Tensor:
        context = self.image_context(features)
        pooled = self.box_roi_pool(features, proposals, image_shapes)
        return self.box_head(pooled, context, [len(p) for p in proposals])


def context_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The context encoder and the FC layers that consume it (phase 3 trains only these)."""
    heads = model.roi_heads
    if not isinstance(heads, ContextRoIHeads):
        raise TypeError("phase 3 needs the context architecture")
    return [
        *heads.context_encoder.parameters(),
        *heads.box_head.parameters(),
        *heads.box_predictor.parameters(),
    ]
