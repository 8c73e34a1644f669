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
- the photometric error and the gradients of the final estimate at that scale.

Three full-resolution cues of the shown disparity, each one channel and cheap: its photometric error
(|left - right warped by it|, 7x7 box), its gradient (3x3 max of the neighbour differences), and where it
differs from the recursion's state (the photometric term chose between neighbours at a depth edge). They
reach the coarse head pooled (mean and max over each cell), and the full-resolution logit directly.

A few small convolutions turn all of it into a logit at the DOM's scale, which reaches full resolution the
way the disparity does: a convex combination with the same weights as the shown output's (or bilinearly
where the DOM has no convex upsampler), plus a learned weighting of the full-resolution cues. The head reads
the network's tensors detached and the network never reads the head, so its weights cannot change the
disparity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .convex_upsample import neighbours_3x3
from .extractor import near_zero_
from .resample import downsample_disparity, upsample_bilinear
from .soft_argmin import soft_argmin
from .warp import warp_horizontal

CUES = ("peak", "entropy", "mrem_moved", "dom_moved", "frame_moved", "photometric", "gradient_x", "gradient_y", "level")
FINE_CUES = ("shown_minus_state", "photometric_7x7", "gradient_3x3")  # full resolution


@dataclass
class ConfidenceInputs:
    """What the head reads of one step, all detached. Disparities at the DOM's scale are in its pixels."""

    dom_features: torch.Tensor  # [B, C, h, w] the last SCS's DOM features
    dom_residual: torch.Tensor  # [B, 1, h, w] the last DOM's residual
    offset_logits: torch.Tensor  # [B, 2R+1, h', w'] the last MREM's finest branch
    estimate: torch.Tensor  # [B, 1, h, w] the final estimate at the DOM's scale
    mrem_input: torch.Tensor  # [B, 1, h, w] the last SCS's input context at that scale
    frame_input: torch.Tensor  # [B, 1, h, w] the first SCS's input context (the previous state or the keyframe estimate)
    left: torch.Tensor  # [B, 3, h, w] the normalised images at the DOM's scale
    right: torch.Tensor
    max_disparity: float  # in pixels of the DOM's scale


def _magnitude(x: torch.Tensor) -> torch.Tensor:
    """log(1 + |x|): pixel distances span 0.01..100, a convolution wants them on one footing."""
    return torch.log1p(x.abs())


def _gradients(d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    padded = F.pad(d, (0, 1, 0, 1), mode="replicate")
    return padded[:, :, :-1, 1:] - d, padded[:, :, 1:, :-1] - d


def cue_maps(inputs: ConfidenceInputs, fine: torch.Tensor) -> torch.Tensor:
    """[B, C + len(CUES) + 2 len(FINE_CUES), h, w]: the DOM features, the cues in CUES order, and the full-resolution
    cues `fine` pooled to the DOM's scale (means, then maxima)."""
    logits = inputs.offset_logits
    if logits.shape[-2:] != inputs.estimate.shape[-2:]:
        logits = F.interpolate(logits, size=inputs.estimate.shape[-2:], mode="nearest")
    shifted = logits - logits.amax(dim=1, keepdim=True)
    weights = torch.exp(shifted)
    total = weights.sum(dim=1, keepdim=True)
    probabilities = weights / total
    peak = 1.0 / total  # the largest probability: exp(0) / total
    entropy = -(probabilities * (shifted - torch.log(total))).sum(dim=1, keepdim=True) / math.log(logits.shape[1])
    d = inputs.estimate
    photometric = (inputs.left - warp_horizontal(inputs.right, d)).abs().mean(dim=1, keepdim=True)
    gx, gy = _gradients(d)
    cues = [peak, entropy, _magnitude(d - inputs.mrem_input), _magnitude(inputs.dom_residual), _magnitude(d - inputs.frame_input),
            photometric, _magnitude(gx), _magnitude(gy), d / inputs.max_disparity]
    factor = fine.shape[-1] // d.shape[-1]
    pooled = [fine, fine] if factor == 1 else [F.avg_pool2d(fine, factor), F.max_pool2d(fine, factor)]
    return torch.cat([inputs.dom_features, *cues, *pooled], dim=1)


def fine_cues(shown: torch.Tensor, state: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """[B, len(FINE_CUES), H, W] from the shown disparity (px) and the normalised full-resolution images."""
    photometric = (left - warp_horizontal(right, shown)).abs().mean(dim=1, keepdim=True)
    photometric = F.avg_pool2d(photometric, 7, 1, 3, count_include_pad=False)
    gx, gy = _gradients(shown)
    gradient = F.max_pool2d(torch.maximum(gx.abs(), gy.abs()), 3, 1, 1)
    return torch.cat([_magnitude(shown - state), torch.log1p(photometric), _magnitude(gradient)], dim=1)


def convex_combine(values: torch.Tensor, logits: torch.Tensor | None, factor: int, weights: torch.Tensor | None = None) -> torch.Tensor:
    """values [B, 1, h, w] -> [B, 1, f*h, f*w]: each full-resolution pixel the convex combination of its coarse
    pixel's 3x3 neighbours, weighted by softmax(logits) ([B, 9*f*f, h, w], the upsampler's order) or by the
    softmax itself (`weights` [B, 9, f*f, h, w], what training caches). Values are not rescaled: a logit, not a disparity."""
    b, _, h, w = values.shape
    neighbours = neighbours_3x3(values).unsqueeze(2)  # [B, 9, 1, h, w]
    if weights is None:
        combined = soft_argmin(logits.view(b, 9, factor * factor, h, w), neighbours).squeeze(1)
    else:
        combined = (weights * neighbours).sum(dim=1)
    return F.pixel_shuffle(combined, factor)


class ConfidenceHead(nn.Module):
    def __init__(self, feature_channels: int, channels: int, stride: int):
        super().__init__()
        self.stride = stride
        cin = feature_channels + len(CUES) + 2 * len(FINE_CUES)
        self.body = nn.Sequential(
            nn.Conv2d(cin, channels, 3, 1, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(channels, channels, 3, 1, 2, dilation=2), nn.LeakyReLU(0.2),
            nn.Conv2d(channels, channels, 3, 1, 4, dilation=4), nn.LeakyReLU(0.2),
            nn.Conv2d(channels, 1, 1),
        )
        near_zero_(self.body[-1])
        # Full resolution: logit = upsampled coarse logit + fine_weights . fine cues + bias.
        self.fine_weights = nn.Parameter(torch.zeros(1, len(FINE_CUES), 1, 1))
        self.bias = nn.Parameter(torch.zeros(1))

    def coarse_logit(self, cues: torch.Tensor) -> torch.Tensor:
        return self.body(cues)

    def full_resolution(self, coarse: torch.Tensor, fine: torch.Tensor, upsample_logits: torch.Tensor | None = None,
                        upsample_weights: torch.Tensor | None = None) -> torch.Tensor:
        """The coarse logit at full resolution, the way the disparity got there, plus the fine cues -> probability."""
        if self.stride == 1:
            logit = coarse
        elif upsample_logits is not None or upsample_weights is not None:
            logit = convex_combine(coarse, upsample_logits, self.stride, upsample_weights)
        else:
            logit = upsample_bilinear(coarse, self.stride)
        return torch.sigmoid(logit + (self.fine_weights * fine).sum(dim=1, keepdim=True) + self.bias)

    def forward(self, inputs: ConfidenceInputs, fine: torch.Tensor, upsample_logits: torch.Tensor | None) -> torch.Tensor:
        """fine: fine_cues(...) of this step."""
        return self.full_resolution(self.coarse_logit(cue_maps(inputs, fine)), fine, upsample_logits)


def at_dom_scale(disparity_full: torch.Tensor, coarse: torch.Tensor | None, coarse_stride: int, stride: int) -> torch.Tensor:
    """A disparity at the DOM's scale: the coarse map when it already lives there, else pooled from full resolution."""
    if coarse is not None and coarse_stride == stride:
        return coarse
    return downsample_disparity(disparity_full, stride)
