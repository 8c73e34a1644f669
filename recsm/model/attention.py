"""Temporal attention (paper section 3.2.2, figure 5b).

Where the temporal context disparity has edges, objects move and disparity changes; the attention
map built from a Sobel filter on the context weights the large branch's residual cost volume, so
the aggregation concentrates there.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .extractor import near_zero_

_SOBEL_X = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0


def sobel_edges(disparity: torch.Tensor) -> torch.Tensor:
    """[B, 1, H, W] -> [B, 3, H, W]: d/dx, d/dy and gradient magnitude (replicate-padded)."""
    kernel = torch.stack([_SOBEL_X, _SOBEL_X.t()]).unsqueeze(1).to(disparity)
    grad = F.conv2d(F.pad(disparity, (1, 1, 1, 1), mode="replicate"), kernel)
    magnitude = torch.sqrt(grad.pow(2).sum(1, keepdim=True) + 1e-6)
    return torch.cat([grad, magnitude], dim=1)


class TemporalAttention(nn.Module):
    """Context disparity at 1/4 -> per-offset weights in (0, 2) for a (2R+1)-channel cost volume."""

    def __init__(self, num_offsets: int, channels: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, channels, 3, 1, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, 1, 2, dilation=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, num_offsets, 3, 1, 1),
        )
        # Near-zero output: weights start at ~1, so attention begins as the identity.
        near_zero_(self.net[-1])

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        # tanh bounds the edge strength: a 40 px depth edge and a 4 px one both read as "edge".
        return 2.0 * torch.sigmoid(self.net(torch.tanh(sobel_edges(context) / 2.0)))
