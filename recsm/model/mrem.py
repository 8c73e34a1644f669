"""Multi-scale residual estimation module (MREM, paper section 3.2.2).

Coarse to fine (small 1/16 -> medium 1/8 -> large 1/4), each branch builds a residual cost volume
around the current estimate, aggregates it with 2-D convolutions (left features and the estimate
as extra input) and turns the logits into a residual by soft-argmin over the offsets.

The residual is what travels between branches: each branch's estimate is the context at its own
scale plus the upsampled residual accumulated so far. Upsampling the residual rather than the
estimate keeps the fine detail of the context (object edges) that a coarse branch cannot carry.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch
from torch import nn

from .attention import TemporalAttention
from .config import BRANCH_NAMES, BRANCH_STRIDES
from .correlation import RowVolume, residual_cost_volume, residual_offsets
from .extractor import conv_bn_relu, near_zero_
from .resample import downsample_disparity, upsample_disparity
from .soft_argmin import soft_argmin


class ResidualBranch(nn.Module):
    """One scale: (features, estimate) -> residual epsilon in pixels of this scale."""

    def __init__(self, feature_channels: int, radius: int, channels: int, layers: int, attention_channels: int = 0):
        super().__init__()
        self.radius = radius
        offsets = 2 * radius + 1
        self.attention = TemporalAttention(offsets, attention_channels) if attention_channels else None
        body = [conv_bn_relu(offsets + feature_channels + 1, channels)]
        body += [conv_bn_relu(channels, channels, dilation=2 if i % 2 else 1) for i in range(layers - 1)]
        self.aggregate = nn.Sequential(*body)
        self.logits = nn.Conv2d(channels, offsets, 3, 1, 1)
        # Near-zero logits give a uniform softmax over symmetric offsets: the branch starts as "no change".
        near_zero_(self.logits)
        self.register_buffer("offsets", residual_offsets(radius).view(1, offsets, 1, 1), persistent=False)

    def forward(self, left: torch.Tensor, volume: RowVolume, estimate: torch.Tensor, context: torch.Tensor,
                keep_logits: dict | None = None) -> torch.Tensor:
        """left features and row_correlation volume at this scale, estimate and context in its pixels.
        `keep_logits`, a dict, receives the offsets' logits under "offsets" (the confidence head reads their shape)."""
        cost = residual_cost_volume(volume, estimate, self.radius)
        if self.attention is not None:
            cost = cost * self.attention(context)
        # The estimate enters as a scale-free value: disparity / width of the search window.
        x = torch.cat([cost, left, estimate / (4.0 * self.radius)], dim=1)
        logits = self.logits(self.aggregate(x))
        if keep_logits is not None:
            keep_logits["offsets"] = logits
        return soft_argmin(logits, self.offsets)


def context_pyramid(context: torch.Tensor, strides: tuple[int, ...]) -> dict[int, torch.Tensor]:
    """The context at every branch stride, each pooled from the next finer one: the same averages
    as pooling from full resolution (sizes are multiples of 16), read from maps 4-16x smaller."""
    pyramid, current, current_stride = {}, context, 1
    for stride in sorted(strides):
        current = downsample_disparity(current, stride // current_stride)
        pyramid[stride], current_stride = current, stride
    return pyramid


@dataclass
class MREMOutput:
    context: torch.Tensor  # the temporal context the MREM refined, full resolution, pixels
    residual: torch.Tensor  # all branches' residuals at the finest branch scale, pixels of that scale
    stride: int  # that scale
    context_coarse: torch.Tensor  # the context at that scale, pixels of that scale
    branches: dict[str, torch.Tensor]  # full-resolution estimate after each branch (for the loss; empty unless kept)
    coarse_state: bool = False  # RecSMConfig.recursion_state == "coarse"
    finest_logits: torch.Tensor | None = None  # the finest branch's offset logits [B, 2R+1, h, w]

    @property
    def coarse(self) -> torch.Tensor:
        """The MREM's estimate at its finest branch scale, pixels of that scale."""
        return self.context_coarse + self.residual

    @cached_property
    def disparity(self) -> torch.Tensor:
        """The MREM's estimate at full resolution (computed once, when first asked): the context plus
        the upsampled residual, or with a coarse state the upsampled coarse estimate."""
        if self.coarse_state:
            return upsample_disparity(self.coarse, self.stride)
        return self.context + upsample_disparity(self.residual, self.stride)


class MREM(nn.Module):
    def __init__(self, feature_channels: int, ranges: tuple[int, int, int], channels: int, layers: int, attention_channels: int,
                 coarse_state: bool = False):
        super().__init__()
        self.coarse_state = coarse_state
        self.branches = nn.ModuleDict(
            {
                name: ResidualBranch(feature_channels, radius, channels, layers, attention_channels if name == "large" else 0)
                for name, radius in zip(BRANCH_NAMES, ranges)
            }
        )

    def forward(
        self, left: dict[str, torch.Tensor], volumes: dict[str, RowVolume], context: torch.Tensor, keep_branches: bool = False
    ) -> MREMOutput:
        """left features and row_correlation volumes per branch name; context full resolution, pixels.

        Nothing is computed at full resolution here unless keep_branches: the caller decides where
        the residual meets the context (an intermediate SCS adds the DOM's residual first)."""
        residual = None  # accumulated residual at the current branch's scale
        branches: dict[str, torch.Tensor] = {}
        previous_stride = None
        contexts = context_pyramid(context, BRANCH_STRIDES)
        kept: dict = {}
        for name, stride in zip(BRANCH_NAMES, BRANCH_STRIDES):
            context_here = contexts[stride]
            if residual is not None:
                residual = upsample_disparity(residual, previous_stride // stride)
            estimate = context_here if residual is None else context_here + residual
            epsilon = self.branches[name](left[name], volumes[name], estimate, context_here, keep_logits=kept)
            residual = epsilon if residual is None else residual + epsilon
            previous_stride = stride
            if keep_branches:
                if self.coarse_state:
                    branches[name] = upsample_disparity(context_here + residual, stride)
                else:
                    branches[name] = context + upsample_disparity(residual, stride)
        return MREMOutput(context=context, residual=residual, stride=previous_stride, context_coarse=contexts[previous_stride],
                          branches=branches, coarse_state=self.coarse_state, finest_logits=kept["offsets"])
