"""Correlation of left and right features for rectified stereo: computed once per frame, looked up per SCS.

A rectified match lies on the same row, so every correlation any branch can ask for is an entry of
the row-wise all-pairs volume V[b, y, x, j] = <left(x, y), right(j, y)> / C, one batched matrix
product per scale (the idea of RAFT-Stereo's correlation pyramid). Each residual branch then needs
only a gather of 2R+2 scalars per pixel from V, not 2R+2 feature vectors: the per-SCS cost of the
search no longer depends on the feature width, which is what keeps stacking SCS cheap.

The volume carries `border` zero columns on each side (the right features are zero-padded before
the product): a lookup that falls outside the image then reads zero by itself, so the per-SCS
lookup needs no in-image mask and no per-candidate clamp, only a clamp of one base column per pixel.

The values are exactly those of correlating left features with right features sampled at x - d - r
with linear interpolation and zero outside the image.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .warp import match_positions


def lookup_border(radius: int) -> int:
    """Zero columns each side of the volume that residual_cost_volume needs for this radius."""
    return 2 * radius + 2


def row_correlation(left: torch.Tensor, right: torch.Tensor, border: int = 0) -> torch.Tensor:
    """left, right [B, C, H, W] -> V [B, H, W, W + 2 border]: V[b, y, x, border + j] = mean_c left[b, c, y, x] * right[b, c, y, j],
    zero in the border columns."""
    channels = left.shape[1]
    if border:
        right = F.pad(right, (border, border))
    return torch.matmul(left.permute(0, 2, 3, 1), right.permute(0, 2, 1, 3)) / channels


def residual_offsets(radius: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Offsets r of the residual cost volume, in the channel order residual_cost_volume returns.

    The order is descending (R .. -R): that is the order in which the shared integer columns line
    up, so no flip is needed in the graph.
    """
    return torch.arange(radius, -radius - 1, -1, device=device, dtype=dtype)


def residual_cost_volume(volume: torch.Tensor, disparity: torch.Tensor, radius: int) -> torch.Tensor:
    """Correlation of each left pixel with the right image at x - (d + r), r in [-R, R].

    volume: row_correlation at this scale with a border of at least lookup_border(radius) columns,
    [B, H, W, W + 2 border]; disparity: [B, 1, H, W] at this scale.
    Returns [B, 2R+1, H, W], channel j holding the offset residual_offsets(R)[j].

    All candidates x - d - r share the fractional part of x - d, so 2R+2 integer columns are looked
    up once and each candidate is the blend of two neighbours (correlation is linear in the right
    feature). Columns outside the image read the volume's zero border.
    """
    width = disparity.shape[-1]
    border = (volume.shape[-1] - width) // 2
    if border < lookup_border(radius):
        raise ValueError(f"radius {radius} needs a volume border of {lookup_border(radius)} columns, got {border}")
    position = match_positions(disparity.detach())
    base = torch.floor(position)
    weight = position - base  # [B, 1, H, W]
    # A base beyond these bounds has every candidate outside the image; clamped, they all land in
    # the zero border, so the clamp changes no value.
    columns = base.clamp(-(radius + 2), width + radius).to(torch.int64).permute(0, 2, 3, 1)
    steps = torch.arange(border - radius, border + radius + 2, device=volume.device)
    corr = torch.gather(volume, 3, columns + steps).permute(0, 3, 1, 2)  # [B, 2R+2, H, W]
    # Candidate r sits between columns base - r and base - r + 1, i.e. steps index R - r and R - r + 1.
    # Blended channels-first: the per-pixel weight then broadcasts over whole contiguous planes.
    return corr[:, : 2 * radius + 1] * (1 - weight) + corr[:, 1:] * weight
