"""Disparity optimisation module (DOM, paper section 3.3.2, after StereoNet's refinement).

One instance, shared by every SCS. Input: the MREM disparity, the left image and the photometric
error of the right image warped by that disparity; conv -> dilated residual blocks -> a residual,
and relu(d + residual). It runs at 1/dom_stride of full resolution because full-resolution
convolutions dominate CPU time; the residual is upsampled and added to the full-resolution MREM
disparity, so the MREM detail is kept.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .extractor import near_zero_

from .resample import downsample_disparity, upsample_disparity
from .warp import warp_horizontal


class DilatedResidualBlock(nn.Module):
    def __init__(self, channels: int, dilation: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, 1, dilation, dilation=dilation, bias=False),
            nn.BatchNorm2d(channels),
            nn.LeakyReLU(0.2, inplace=True),
            nn.Conv2d(channels, channels, 3, 1, dilation, dilation=dilation, bias=False),
            nn.BatchNorm2d(channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.leaky_relu(x + self.body(x), 0.2)


class DOM(nn.Module):
    def __init__(self, channels: int, dilations: tuple[int, ...], stride: int, photometric: bool, max_disparity: int):
        super().__init__()
        self.stride = stride
        self.photometric = photometric
        self.max_disparity = float(max_disparity)
        cin = 1 + 3 + (3 if photometric else 0)
        self.head = nn.Sequential(
            nn.Conv2d(cin, channels, 3, 1, 1, bias=False), nn.BatchNorm2d(channels), nn.LeakyReLU(0.2, inplace=True)
        )
        self.blocks = nn.Sequential(*(DilatedResidualBlock(channels, d) for d in dilations))
        self.residual = nn.Conv2d(channels, 1, 3, 1, 1)
        near_zero_(self.residual)  # starts as the identity: relu(d + ~0)

    def forward(self, disparity: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """disparity [B,1,H,W] px at full resolution; left/right normalised images [B,3,H,W]."""
        d = downsample_disparity(disparity, self.stride)
        if self.stride > 1:
            left = F.avg_pool2d(left, self.stride)
            right = F.avg_pool2d(right, self.stride)
        inputs = [d / self.max_disparity, left]
        if self.photometric:
            inputs.append(left - warp_horizontal(right, d.detach()))
        residual = self.residual(self.blocks(self.head(torch.cat(inputs, dim=1))))
        return F.relu(disparity + upsample_disparity(residual, self.stride))
