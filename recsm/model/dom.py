"""Disparity optimisation module (DOM, paper section 3.3.2, after StereoNet's refinement).

One instance, shared by every SCS. Input: the MREM disparity, the left image and the photometric
error of the right image warped by that disparity; conv -> dilated residual blocks -> a residual,
and relu(d + residual). The paper runs it at full resolution; on a CPU those convolutions cost more
than everything else together, so it runs at 1/dom_stride. Only the residual is brought back to
full resolution and added to the full-resolution MREM disparity, so the context's detail is kept
where nothing changes. With `dom_upsample="convex"` the residual that leaves the step (the last SCS's)
is upsampled by a learned convex combination that puts edges where the image has them; residuals
that only feed the next SCS are upsampled bilinearly, which costs a tenth as much.

With `image_blocks` > 0 the first of the dilated blocks see the left image alone. They do not
depend on the disparity, so they run once per frame (`prepare`), and each SCS adds their features
to its own head's (disparity and photometric error) before the remaining blocks, as RAFT computes
its context features once for all its iterations: the DOM's share of each further SCS shrinks by
the blocks moved.

At 1/dom_stride the pooled image no longer says where inside a cell an edge lies. Two fixed terms, neither
learned, bias the convex upsampler's weights towards the right neighbours: the colour guidance (per frame,
from the full-resolution left image) and the photometric one (per step, from the coarse estimate it upsamples;
see convex_upsample.py). The photometric term shapes only what a user sees: the recursion's state is the
same estimate upsampled without it, because inside the recursion its choices amplify a small change of the
state into a different choice (docs/design.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .convex_upsample import ConvexUpsampler, colour_distances, match_costs
from .extractor import near_zero_
from .mrem import MREMOutput
from .resample import downsample_disparity, pooled_upsample, space_to_depth, upsample_disparity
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


@dataclass
class DOMFrame:
    """What the DOM needs of one frame, shared by every SCS: the normalised images at its scale and
    the features of its image-only blocks (None without them)."""

    left: torch.Tensor
    right: torch.Tensor
    image_features: torch.Tensor | None
    upsample_bias: torch.Tensor | None = None  # the upsampler's weight logits drawn from the full-resolution image
    # The normalised images at half resolution, where match_costs scores the output's candidates (None: off).
    match_left: torch.Tensor | None = None
    match_right: torch.Tensor | None = None


def _head(cin: int, channels: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, channels, 3, 1, 1, bias=False), nn.BatchNorm2d(channels), nn.LeakyReLU(0.2, inplace=True))


class DOM(nn.Module):
    def __init__(self, channels: int, dilations: tuple[int, ...], stride: int, max_disparity: int,
                 upsample: str = "bilinear", image_blocks: int = 0, upsample_guidance: float = 0.0,
                 upsample_photometric: float = 0.0):
        super().__init__()
        self.stride = stride
        if upsample_guidance and not (upsample == "convex" and stride > 1):
            raise ValueError("upsample_guidance weighs the convex upsampler's neighbours: it needs upsample='convex' and stride > 1")
        self.upsample_guidance = float(upsample_guidance)
        if upsample_photometric and not (upsample == "convex" and stride > 1):
            raise ValueError("upsample_photometric scores the convex upsampler's neighbours: it needs upsample='convex' and stride > 1")
        self.upsample_photometric = float(upsample_photometric)
        self.max_disparity = float(max_disparity)
        self.image_blocks = None
        if image_blocks:
            self.image_head = _head(3, channels)
            self.image_blocks = nn.Sequential(*(DilatedResidualBlock(channels, d) for d in dilations[:image_blocks]))
        # Per SCS: the disparity, the photometric error and (without image-only blocks) the image.
        cin = 1 + (0 if image_blocks else 3) + 3
        self.head = _head(cin, channels)
        self.blocks = nn.Sequential(*(DilatedResidualBlock(channels, d) for d in dilations[image_blocks:]))
        self.residual = nn.Conv2d(channels, 1, 3, 1, 1)
        near_zero_(self.residual)  # starts as the identity: relu(d + ~0)
        self.upsampler = None
        if upsample == "convex" and stride > 1:
            self.upsampler = ConvexUpsampler(channels, stride)

    def prepare(self, left: torch.Tensor, right: torch.Tensor) -> DOMFrame:
        """Normalised full-resolution images -> what every SCS of this frame shares (computed once)."""
        # The full-resolution left image in each cell's channels: what the colour guidance compares.
        pixels = space_to_depth(left, self.stride) if self.upsample_guidance else None
        match_left, match_right = None, None
        if self.upsample_photometric:
            match_left, match_right = F.avg_pool2d(left, 2), F.avg_pool2d(right, 2)
        if self.stride > 1:
            left, right = F.avg_pool2d(left, self.stride), F.avg_pool2d(right, self.stride)
        image_features, upsample_bias = None, None
        if self.image_blocks is not None:
            image_features = self.image_blocks(self.image_head(left))
        if self.upsample_guidance:
            upsample_bias = -self.upsample_guidance * colour_distances(pixels, left, self.stride)
        return DOMFrame(left, right, image_features, upsample_bias, match_left, match_right)

    # No forward(): the model calls refine() once per SCS and add_residual() once or twice on its result.
    def refine(self, estimate: MREMOutput, frame: DOMFrame, keep: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """estimate: the MREM's output; frame: from prepare().
        Returns the residual at the DOM's scale and the features it came from. `keep`, a dict, receives the
        photometric difference the DOM read (left - right warped by the estimate) under "photometric"."""
        d = self._estimate_at_dom_scale(estimate)
        inputs = [d / self.max_disparity]
        if frame.image_features is None:
            inputs.append(frame.left)
        inputs.append(frame.left - warp_horizontal(frame.right, d.detach()))
        if keep is not None:
            keep["photometric"] = inputs[-1]
        x = self.head(torch.cat(inputs, dim=1))
        if frame.image_features is not None:
            x = x + frame.image_features
        features = self.blocks(x)
        return self.residual(features), features

    def add_residual(self, estimate: MREMOutput, refined: tuple[torch.Tensor, torch.Tensor], frame: DOMFrame, sharp: bool,
                     shown: bool = False) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """relu(MREM estimate + DOM residual) at full resolution; `sharp` picks convex over bilinear
        upsampling when the DOM has an upsampler (the model uses it where an output leaves the graph).

        With `shown` (sharp, and the photometric term on) returns (state, shown): the same coarse estimate
        upsampled without the photometric term, the recursion's next state, and with it, what a user sees."""
        residual, features = refined
        if shown and not (sharp and frame.match_left is not None):
            raise ValueError("add_residual: a shown output differs from the state only with sharp=True and the photometric term on")
        if estimate.coarse_state and estimate.stride == self.stride:
            # The whole estimate lives at the DOM's scale: it is upsampled, not added to the context.
            coarse = estimate.coarse + residual
            if sharp and self.upsampler is not None:
                logits = self.upsampler.logits(features, frame.upsample_bias)
                state = F.relu(self.upsampler.combine(coarse, logits))
                if not shown:
                    return state
                # Scored at half resolution: as good as full resolution on the dev clips, a quarter of the work.
                costs = match_costs(coarse, frame.match_left, frame.match_right, self.stride, self.stride // 2,
                                    self.upsample_photometric)
                return state, F.relu(self.upsampler.combine(coarse, logits + costs))
            return F.relu(upsample_disparity(coarse, self.stride))
        if frame.match_left is not None:
            raise ValueError("upsample_photometric scores whole disparities: it needs the coarse recursion state at the DOM's stride")
        if sharp and self.upsampler is not None:
            return F.relu(estimate.disparity + self.upsampler(residual, features, frame.upsample_bias))
        if estimate.stride == self.stride:
            # Both residuals live at one scale and upsampling is linear: add them first, upsample once.
            return F.relu(estimate.context + upsample_disparity(estimate.residual + residual, self.stride))
        return F.relu(estimate.disparity + upsample_disparity(residual, self.stride))

    def _estimate_at_dom_scale(self, estimate: MREMOutput) -> torch.Tensor:
        """downsample_disparity(estimate.disparity, stride), from the coarse parts when the MREM's
        residual is already at the DOM's scale (the pooled context is the MREM's own); with a coarse
        state, the coarse estimate itself."""
        if estimate.stride == self.stride:
            if estimate.coarse_state:
                return estimate.coarse
            return estimate.context_coarse + pooled_upsample(estimate.residual, self.stride)
        return downsample_disparity(estimate.disparity, self.stride)
