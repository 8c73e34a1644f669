"""A full-range stereo network for cost comparison only (the PSMNet/GwcNet class RecSM claims to beat).

Same feature pyramid as the RecSM preset, a correlation cost volume over the whole range
0..max_disparity at 1/4 resolution, a 2-D aggregation as deep as RecSM's three large branches
together, soft-argmin, upsampling. Never trained: its accuracy is not the point, its cost is.
"""

from __future__ import annotations

import torch
from torch import nn

from recsm.config import IMAGE_MEAN, IMAGE_STD, RecSMConfig
from recsm.extractor import FeaturePyramid, conv_bn_relu
from recsm.resample import upsample_disparity
from recsm.warp import residual_cost_volume, residual_offsets


class FullRangeReference(nn.Module):
    STRIDE = 4

    def __init__(self, cfg: RecSMConfig):
        super().__init__()
        self.features = FeaturePyramid(cfg.backbone)
        self.radius = cfg.max_disparity // self.STRIDE // 2
        candidates = 2 * self.radius + 1
        depth = cfg.aggregation_layers * cfg.num_scs
        layers = [conv_bn_relu(candidates + self.features.channels, cfg.aggregation_channels)]
        layers += [conv_bn_relu(cfg.aggregation_channels, cfg.aggregation_channels, dilation=2 if i % 2 else 1) for i in range(depth - 1)]
        self.aggregate = nn.Sequential(*layers)
        self.logits = nn.Conv2d(cfg.aggregation_channels, candidates, 3, 1, 1)
        self.register_buffer("candidates", (self.radius + residual_offsets(self.radius)).view(1, -1, 1, 1), persistent=False)
        self.register_buffer("mean", 255.0 * torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", 255.0 * torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        both = self.features(torch.cat([(left - self.mean) / self.std, (right - self.mean) / self.std]))["large"]
        l, r = both[:1], both[1:]
        center = torch.zeros_like(l[:, :1]) + float(self.radius)
        cost = residual_cost_volume(l, r, center, self.radius)
        probabilities = torch.softmax(self.logits(self.aggregate(torch.cat([cost, l], 1))), 1)
        return upsample_disparity((probabilities * self.candidates).sum(1, keepdim=True), self.STRIDE)
