"""Per-pixel confidence: the probability that the shown disparity satisfies KITTI's rule (error <= 3 px or
<= 5 % of the true disparity), learned from what the network computed for that disparity.

A photometric error of the output sees only whether the right view agrees; it is blind where most wrong
pixels are (occlusions, textureless and repeated texture, thin structures; docs/design.md). The head sees, at
the DOM's scale, what only the network knows:

- the DOM's features of the last SCS (image context and the refinement's own view of the estimate);
- the shape of the finest MREM branch's cost over its offsets: the peak probability and the entropy of the
  softmax (a flat or two-peaked cost is an ambiguous match: the classical peak-ratio and curvature measures);
- how far the last SCS's MREM and DOM still moved the estimate, and how far the whole step moved it from
  the previous frame's state (a recursion that is still travelling has not settled);
- the photometric error the DOM itself read, and the gradients of the final estimate.

Every cue is a tensor the step computed anyway, or a few elementwise operations at 1/4 on one: the head must
cost under 5 % of a K=3 step on a CPU (benchmarks/confidence_cost.py). Full-resolution cues and the convex
upsampler's weights ranked pixels better on the dev clips but cost a third of the step (docs/experiments.md,
c2), so two small convolutions at 1/4 give a logit that is upsampled bilinearly. The head reads the network's
tensors detached and the network never reads the head, so its weights cannot change the disparity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .extractor import near_zero_
from .resample import downsample_disparity, upsample_bilinear

CUES = ("peak", "entropy", "mrem_moved", "dom_moved", "frame_moved", "photometric", "gradient_x", "gradient_y", "level")


@dataclass
class ConfidenceInputs:
    """What the head reads of one step, all detached. Disparities at the DOM's scale are in its pixels."""

    dom_features: torch.Tensor  # [B, C, h, w] the last SCS's DOM features
    dom_residual: torch.Tensor  # [B, 1, h, w] the last DOM's residual
    offset_logits: torch.Tensor  # [B, 2R+1, h', w'] the last MREM's finest branch
    estimate: torch.Tensor  # [B, 1, h, w] the final estimate at the DOM's scale
    mrem_input: torch.Tensor  # [B, 1, h, w] the last SCS's input context at that scale
    frame_input: torch.Tensor  # [B, 1, h, w] the first SCS's input context (the previous state or the keyframe estimate)
    photometric: torch.Tensor  # [B, 3, h, w] left - right warped by the last MREM's estimate, as the DOM read it
    max_disparity: float  # in pixels of the DOM's scale


def _magnitude(x: torch.Tensor) -> torch.Tensor:
    """log(1 + |x|): pixel distances span 0.01..100, a convolution wants them on one footing."""
    return torch.log1p(x.abs())


def _gradients(d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    padded = F.pad(d, (0, 1, 0, 1), mode="replicate")
    return padded[:, :, :-1, 1:] - d, padded[:, :, 1:, :-1] - d


def cue_maps(inputs: ConfidenceInputs) -> torch.Tensor:
    """[B, C + len(CUES), h, w]: the DOM features and the cues, in CUES order."""
    logits = inputs.offset_logits
    if logits.shape[-2:] != inputs.estimate.shape[-2:]:
        logits = F.interpolate(logits, size=inputs.estimate.shape[-2:], mode="nearest")
    shifted = logits - logits.amax(dim=1, keepdim=True)
    weights = torch.exp(shifted)
    total = weights.sum(dim=1, keepdim=True)
    peak = 1.0 / total  # the largest probability: exp(0) / total
    entropy = -((weights / total) * (shifted - torch.log(total))).sum(dim=1, keepdim=True) / math.log(logits.shape[1])
    d = inputs.estimate
    gx, gy = _gradients(d)
    cues = [peak, entropy, _magnitude(d - inputs.mrem_input), _magnitude(inputs.dom_residual), _magnitude(d - inputs.frame_input),
            inputs.photometric.abs().mean(dim=1, keepdim=True), _magnitude(gx), _magnitude(gy), d / inputs.max_disparity]
    return torch.cat([inputs.dom_features, *cues], dim=1)


class ConfidenceHead(nn.Module):
    def __init__(self, feature_channels: int, channels: int, stride: int):
        super().__init__()
        self.stride = stride
        self.body = nn.Sequential(
            nn.Conv2d(feature_channels + len(CUES), channels, 3, 1, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(channels, channels, 3, 1, 2, dilation=2), nn.LeakyReLU(0.2),
            nn.Conv2d(channels, 1, 1),
        )
        near_zero_(self.body[-1])

    def coarse_logit(self, cues: torch.Tensor) -> torch.Tensor:
        return self.body(cues)

    def full_resolution_logit(self, coarse: torch.Tensor) -> torch.Tensor:
        """The coarse logit brought to full resolution (bilinear: a fixed 3x3 convolution and a pixel shuffle)."""
        return coarse if self.stride == 1 else upsample_bilinear(coarse, self.stride)

    def full_resolution(self, coarse: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.full_resolution_logit(coarse))

    @torch.no_grad()
    def fold_logit_scaling(self, scale: float, offset: float) -> None:
        """sigmoid(scale * logit + offset) from now on, folded into the last convolution (Platt scaling): the
        bilinear return is linear, so the graph and its cost stay as they were."""
        last = self.body[-1]
        last.weight.mul_(scale)
        last.bias.mul_(scale).add_(offset)

    def forward(self, inputs: ConfidenceInputs) -> torch.Tensor:
        return self.full_resolution(self.coarse_logit(cue_maps(inputs)))


def at_dom_scale(disparity_full: torch.Tensor, coarse: torch.Tensor | None, coarse_stride: int, stride: int) -> torch.Tensor:
    """A disparity at the DOM's scale: the coarse map when it already lives there, else pooled from full resolution."""
    if coarse is not None and coarse_stride == stride:
        return coarse
    return downsample_disparity(disparity_full, stride)
