"""Keyframe (init) path: a full-range search that needs only the two images.

The paper seeds d_0 from a slow accurate network (PSMNet). A bundle must be self-contained, so the
model carries its own seed: a correlation cost volume over the whole range 0..max_disparity at
1/16, aggregated and soft-argmin'd into a coarse disparity, which the SCS stack then refines.
The full range is the residual search around the middle of the range with half its width as
radius, so it shares the correlation volume of the small branches.
"""

from __future__ import annotations

import torch
from torch import nn

from .correlation import RowVolume, residual_cost_volume, residual_offsets
from .extractor import conv_bn_relu
from .resample import upsample_disparity
from .soft_argmin import soft_argmin


class KeyframeHead(nn.Module):
    STRIDE = 16

    def __init__(self, feature_channels: int, channels: int, max_disparity: int):
        super().__init__()
        self.radius = max_disparity // self.STRIDE // 2
        self.center = float(self.radius)
        candidates = 2 * self.radius + 1
        self.aggregate = nn.Sequential(
            conv_bn_relu(candidates + feature_channels, channels),
            conv_bn_relu(channels, channels, dilation=2),
            conv_bn_relu(channels, channels, dilation=4),
            conv_bn_relu(channels, channels),
        )
        self.logits = nn.Conv2d(channels, candidates, 3, 1, 1)
        self.register_buffer(
            "candidates", (self.center + residual_offsets(self.radius)).view(1, candidates, 1, 1), persistent=False
        )

    def forward(self, left_small: torch.Tensor, volume_small: RowVolume) -> torch.Tensor:
        """1/16 left features and row_correlation volume -> full-resolution coarse disparity in pixels."""
        center = torch.zeros_like(left_small[:, :1]) + self.center
        cost = residual_cost_volume(volume_small, center, self.radius)
        logits = self.logits(self.aggregate(torch.cat([cost, left_small], dim=1)))
        disparity = soft_argmin(logits, self.candidates)
        return upsample_disparity(disparity, self.STRIDE)
