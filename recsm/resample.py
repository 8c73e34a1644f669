"""Moving disparity maps between scales: values are in pixels, so they scale with the resolution."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def downsample_disparity(disparity: torch.Tensor, factor: int) -> torch.Tensor:
    """Average-pool by `factor` and divide the values by it. factor 1 returns the input."""
    if factor == 1:
        return disparity
    return F.avg_pool2d(disparity, factor) / factor


def upsample_disparity(disparity: torch.Tensor, factor: int) -> torch.Tensor:
    """Bilinear upsampling by `factor`, values multiplied by it. factor 1 returns the input."""
    if factor == 1:
        return disparity
    return F.interpolate(disparity, scale_factor=factor, mode="bilinear", align_corners=False) * factor
