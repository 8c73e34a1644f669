"""Reseeding the recursion from the full-range search, per pixel, inside every step.

The step is a local search: each branch looks a few pixels around the previous state. Where that state
is far from the truth (a poor first frame, a region that appears from behind an object) the error is
worked off a few pixels per frame, and the moving front of that correction is where a tiny difference
of the seed grows into pixels of disagreement (docs/design-notes.md). The keyframe head's full-range
search at 1/16 costs about 1 % of a step and needs only the frame, so every step can run it; a gate per
1/16 pixel, from the correlation around both hypotheses, moves SCS 1's coarsest estimate towards the
head's where the previous state matches worse. It starts nearly closed, so weights trained without it
load and compute nearly what they computed.
"""

from __future__ import annotations

import torch
from torch import nn

from .correlation import RowVolume, residual_cost_volume
from .extractor import conv_bn_relu, near_zero_

GATE_BIAS = -4.0  # sigmoid(-4) = 0.018: nearly closed, with enough slope for the gate to learn


class ReseedGate(nn.Module):
    def __init__(self, radius: int, channels: int = 16):
        super().__init__()
        self.radius = radius
        offsets = 2 * radius + 1
        self.body = conv_bn_relu(2 * offsets + 1, channels)
        self.gate = nn.Conv2d(channels, 1, 3, 1, 1)
        near_zero_(self.gate)
        nn.init.constant_(self.gate.bias, GATE_BIAS)

    def forward(self, volume: RowVolume, estimate: torch.Tensor, candidate: torch.Tensor) -> torch.Tensor:
        """volume: the 1/16 row_correlation; estimate, candidate [B,1,h,w] in 1/16 pixels (the previous state
        and the head's full-range estimate) -> the residual gate * (candidate - estimate) to add to estimate."""
        candidate = candidate.detach()  # the head stays the keyframe's: the gate learns when to trust it
        jump = candidate - estimate
        x = torch.cat([residual_cost_volume(volume, estimate, self.radius), residual_cost_volume(volume, candidate, self.radius),
                       jump / (4.0 * self.radius)], dim=1)
        return torch.sigmoid(self.gate(self.body(x))) * jump
