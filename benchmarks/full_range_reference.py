"""Full-range stereo networks for cost comparison only: what RecSM's residual search replaces.

Both use the RecSM preset's feature pyramid and search the whole range 0..max_disparity at 1/4
resolution, then soft-argmin and upsample. Never trained: their accuracy is not the point, their
cost is.

- `GroupCorrelation3D` is the PSMNet/GwcNet class the paper compares against: a 4-D group-wise
  correlation volume [groups, D, H, W] (GwcNet) aggregated by 3-D convolutions. Its width is the
  preset's aggregation width and its depth that of one RecSM branch (aggregation layers + the
  output layer); PSMNet and GwcNet themselves stack about 25 such layers at the same width.
- `Correlation2D` is the cheaper DispNetC class: the 49 correlation channels aggregated by 2-D
  convolutions as deep as RecSM's three large branches together. Shown beside, for perspective.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from recsm.model.config import IMAGE_MEAN, IMAGE_STD, RecSMConfig
from recsm.model.correlation import all_pairs_correlation, residual_offsets
from recsm.model.extractor import FeaturePyramid, conv_bn_relu
from recsm.model.resample import upsample_disparity
from recsm.model.soft_argmin import soft_argmin

STRIDE = 4


class _QuarterFeatures(nn.Module):
    def __init__(self, cfg: RecSMConfig):
        super().__init__()
        self.features = FeaturePyramid(cfg.backbone)
        self.register_buffer("mean", 255.0 * torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", 255.0 * torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        both = self.features(torch.cat([(left - self.mean) / self.std, (right - self.mean) / self.std]))["large"]
        return both[:1], both[1:]


def conv3d_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv3d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm3d(cout), nn.ReLU(inplace=True))


class GroupCorrelation3D(nn.Module):
    GROUPS = 8

    def __init__(self, cfg: RecSMConfig):
        super().__init__()
        self.features = _QuarterFeatures(cfg)
        self.candidates = cfg.max_disparity // STRIDE
        width = cfg.aggregation_width(0)  # SCS 1's, the widest
        layers = [conv3d_bn_relu(self.GROUPS, width)]
        layers += [conv3d_bn_relu(width, width) for _ in range(cfg.aggregation_layers - 1)]
        self.aggregate = nn.Sequential(*layers, nn.Conv3d(width, 1, 3, 1, 1))
        self.register_buffer("values", torch.arange(self.candidates, dtype=torch.float32).view(1, -1, 1, 1), persistent=False)

    def group_correlation(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """[B, C, H, W] x 2 -> [B, G, D, H, W]: per channel group, mean of left(x) * right(x - d); 0 where x < d."""
        b, c, h, w = left.shape
        slices = []
        for d in range(self.candidates):
            if d >= w:
                shifted = torch.zeros_like(right)
            else:
                shifted = F.pad(right[..., : w - d], (d, 0)) if d else right
            slices.append((left * shifted).view(b, self.GROUPS, c // self.GROUPS, h, w).mean(2))
        return torch.stack(slices, dim=2)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        l, r = self.features(left, right)
        logits = self.aggregate(self.group_correlation(l, r)).squeeze(1)  # [B, D, H, W]
        return upsample_disparity(soft_argmin(logits, self.values), STRIDE)


def full_range_cost(volume: torch.Tensor, radius: int) -> torch.Tensor:
    """volume [B, H, W, W] (all_pairs_correlation) -> [B, 2R+1, H, W]: channel j is disparity 2R - j
    (RecSM's descending candidate order), V[b, y, x, x - d], zero where x - d falls left of the image.

    Every candidate of a full-range search is an integer column left of x: a gather with a mask."""
    batch, height, width = volume.shape[:3]
    x = torch.arange(width, device=volume.device).view(1, 1, width, 1)
    cols = x - torch.arange(2 * radius, -1, -1, device=volume.device)  # [1, 1, W, 2R+1]
    inside = (cols >= 0).to(volume.dtype)
    # Expanded from the volume's own shape, so the exporter keeps this a runtime index, not a folded constant.
    index = cols.clamp(min=0).expand(batch, height, width, 2 * radius + 1)
    return (torch.gather(volume, 3, index) * inside).permute(0, 3, 1, 2)


class Correlation2D(nn.Module):
    def __init__(self, cfg: RecSMConfig):
        super().__init__()
        self.features = _QuarterFeatures(cfg)
        self.radius = cfg.max_disparity // STRIDE // 2
        candidates = 2 * self.radius + 1
        depth = cfg.aggregation_layers * cfg.num_scs
        width = cfg.aggregation_width(0)  # SCS 1's, the widest
        layers = [conv_bn_relu(candidates + cfg.backbone.fpn_channels, width)]
        layers += [conv_bn_relu(width, width, dilation=2 if i % 2 else 1) for i in range(depth - 1)]
        self.aggregate = nn.Sequential(*layers)
        self.logits = nn.Conv2d(width, candidates, 3, 1, 1)
        self.register_buffer("values", (self.radius + residual_offsets(self.radius)).view(1, -1, 1, 1), persistent=False)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        l, r = self.features(left, right)
        cost = full_range_cost(all_pairs_correlation(l, r), self.radius)
        logits = self.logits(self.aggregate(torch.cat([cost, l], 1)))
        return upsample_disparity(soft_argmin(logits, self.values), STRIDE)


REFERENCES = {"full-range 3-D (PSMNet/GwcNet class)": GroupCorrelation3D, "full-range 2-D (DispNetC class)": Correlation2D}
