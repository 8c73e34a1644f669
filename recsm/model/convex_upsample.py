"""Learned convex upsampling (RAFT, Teed & Deng 2020) of a coarse disparity map.

Each full-resolution pixel is a convex combination of the 3x3 coarse neighbours around its coarse
pixel, with weights predicted from features at the coarse scale. Unlike bilinear upsampling it
can put a depth edge exactly where the image has one, so a refinement at 1/4 still gives sharp
full-resolution edges. Built from Pad, Slice, the written-out soft-argmin and DepthToSpace: exportable at any
opset ONNX Runtime and TensorRT run.
"""

from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F
from torch import nn

from .extractor import near_zero_
from .resample import space_to_depth
from .soft_argmin import soft_argmin


def neighbours_3x3(x: torch.Tensor) -> torch.Tensor:
    """[B, C, H, W] -> [B, 9 * C, H, W]: the 3x3 neighbourhood of every pixel (replicate at borders),
    neighbour n of channel c at n * C + c."""
    h, w = x.shape[-2:]
    padded = F.pad(x, (1, 1, 1, 1), mode="replicate")
    return torch.cat([padded[:, :, dy : dy + h, dx : dx + w] for dy in range(3) for dx in range(3)], dim=1)


def colour_distances(pixels: torch.Tensor, cells: torch.Tensor, factor: int) -> torch.Tensor:
    """What a joint-bilateral upsampling weighs, in the upsampler's logit order: ||I(p) - cells(n)||^2 for
    every full-resolution pixel p of a cell and each of the cell's 3x3 neighbour cells n.

    pixels [B, C * f * f, h, w] an image I rearranged by resample.space_to_depth (f = factor), cells [B, C, h, w]
    its f x f averages -> [B, 9 * f * f, h, w].
    -w times this, added to the weight logits, makes a pixel draw its disparity mostly from the neighbour
    cells whose colour it shares: the output's depth edge follows the image's edge inside a cell. Nothing
    here is learned, so it holds on photographs the learned logits never saw (docs/design.md)."""
    b, c, h, w = cells.shape
    f2 = factor * factor
    # Channel by channel, as sums of products: elementwise ops a runtime can fuse (no reduction over a
    # middle axis, no Pow, nothing larger than the [B, 9, f2, h, w] result).
    total = None
    for channel in range(c):
        difference = pixels[:, channel * f2 : (channel + 1) * f2].unsqueeze(1) - neighbours_3x3(cells[:, channel : channel + 1]).unsqueeze(2)
        total = difference * difference if total is None else total + difference * difference
    return total.view(b, 9 * f2, h, w)


def match_costs(disparity: torch.Tensor, left: torch.Tensor, right: torch.Tensor, factor: int, sub: int, weight: float,
                window: int = 3) -> torch.Tensor:
    """A photometric term for the upsampler's weight logits, in its logit order: for every full-resolution pixel
    p of a cell and each of the cell's 3x3 neighbour cells n, -weight times how badly n's disparity matches
    around p.

    disparity [B, 1, h, w] the coarse estimate (pixels of the coarse scale; detached: the cost only ranks
    candidates), left/right [B, C, sub*h, sub*w] the normalised images at a matching scale `sub` times finer
    than the estimate (sub divides factor) -> [B, 9 * factor^2, h, w]. The cost is the mean absolute colour
    difference between the left image and the right one sampled at x - d_n (linear between columns, borders
    replicated), box-filtered window x window at the matching scale; every full-resolution pixel reads the
    matching pixel it lies in. The learned logits and the colour guidance can only say which neighbour looks
    alike; this says which neighbour's depth the right view confirms, so where a cell straddles a depth edge
    each pixel takes the side that matches. Nothing here is learned (docs/design.md)."""
    b, _, h, w = disparity.shape
    if factor % sub:
        raise ValueError(f"match_costs: the matching scale must divide the upsampling factor, got sub={sub} and factor={factor}")
    if tuple(left.shape[-2:]) != (sub * h, sub * w) or left.shape != right.shape or left.shape[0] != b:
        raise ValueError(f"match_costs: left and right must both be [{b}, C, {sub * h}, {sub * w}] ({sub} times the estimate's "
                         f"{h}x{w}), got {tuple(left.shape)} and {tuple(right.shape)}")
    height, width, channels = sub * h, sub * w, left.shape[1]
    candidates = neighbours_3x3(disparity.detach()) * sub  # [B, 9, h, w] in pixels of the matching scale
    if sub > 1:
        candidates = F.interpolate(candidates, scale_factor=sub, mode="nearest")
    # One flat row index per (candidate, pixel), in that order, so the gathered colours line up with the left
    # image by a broadcast over the candidate axis (a broadcast over an inner axis is several times slower on
    # ONNX Runtime). The row offset is added as an integer after the column is cut to one: added in fp32 to a
    # column of a large image, it would eat the fraction. Linear between the two columns around x - d, so the
    # cost, and with it the output, moves continuously with the disparity: a nearest column would let the
    # last bit of a disparity (another runtime's rounding) switch a pixel's choice.
    device = disparity.device
    x = torch.arange(width, dtype=candidates.dtype, device=device).view(1, 1, 1, width)
    row_start = (torch.arange(b, dtype=torch.int32, device=device).view(b, 1, 1, 1) * (height * width)
                 + torch.arange(height, dtype=torch.int32, device=device).view(1, 1, height, 1) * width)
    position = (x - candidates).clamp(0, width - 1)
    column = position.floor()
    fraction = (position - column).unsqueeze(-1)
    column = column.to(torch.int32)
    rows = right.permute(0, 2, 3, 1).reshape(b * height * width, channels)
    below = torch.index_select(rows, 0, (column + row_start).reshape(-1))
    above = torch.index_select(rows, 0, ((column + 1).clamp(max=width - 1) + row_start).reshape(-1))
    below, above = below.view(b, 9, height, width, channels), above.view(b, 9, height, width, channels)
    picked = below + fraction * (above - below)
    cost = (picked - left.permute(0, 2, 3, 1).unsqueeze(1)).abs().sum(-1)  # [B, 9, H', W']
    if window > 1:
        cost = F.avg_pool2d(cost, window, 1, window // 2, count_include_pad=False)
    # Scaled at the matching scale, before the channel gather fans it out factor^2 / sub^2 times: by the weights of
    # space_to_depth's one-hot convolution (a constant, so the int8 export keeps it fp32) where there is one.
    scale = -weight / channels
    cost = space_to_depth(cost, sub, scale) if sub > 1 else cost * scale  # [B, 9 * sub^2, h, w]
    return cost[:, _full_resolution_order(factor, sub)]


@lru_cache(maxsize=None)
def _full_resolution_order(factor: int, sub: int) -> list[int]:
    """Channel n * factor^2 + i * factor + j (the upsampler's order: neighbour n, row i and column j inside
    the cell) reads neighbour n's cost at the matching pixel (i, j) lies in."""
    ratio = factor // sub
    return [n * sub * sub + (i // ratio) * sub + j // ratio for n in range(9) for i in range(factor) for j in range(factor)]


class ConvexUpsampler(nn.Module):
    def __init__(self, feature_channels: int, factor: int):
        super().__init__()
        self.factor = factor
        self.mask = nn.Conv2d(feature_channels, 9 * factor * factor, 1)
        # Near-zero logits: equal weights, a 3x3 box filter of the nearest coarse values.
        near_zero_(self.mask)

    def forward(self, values: torch.Tensor, features: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
        """values [B, 1, h, w] (pixels of the coarse scale), features [B, C, h, w], bias per-frame
        weight logits (the colour guidance) or None -> [B, 1, f*h, f*w] in full-resolution pixels."""
        return self.combine(values, self.logits(features, bias))

    def logits(self, features: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
        """The weight logits [B, 9 * f * f, h, w]: learned from the features, plus bias if given."""
        logits = self.mask(features)
        return logits if bias is None else logits + bias

    def combine(self, values: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        """The convex combination of values' 3x3 neighbours that logits weigh -> [B, 1, f*h, f*w] full-resolution pixels."""
        b, _, h, w = values.shape
        logits = logits.view(b, 9, self.factor * self.factor, h, w)
        combined = soft_argmin(logits, neighbours_3x3(values).unsqueeze(2)).squeeze(1)  # [B, f2, h, w]
        return F.pixel_shuffle(combined * self.factor, self.factor)
