"""Horizontal-only sampling for rectified stereo.

Rectified stereo only ever samples along x, so a 1-D linear interpolation (two Gathers and a blend)
replaces GridSample: it exports at any opset, runs on TensorRT, and is cheaper on CPU kernels.
Samples outside the image read as zero (the same as GridSample's zero padding with
align_corners=True): out-of-image matches then contribute nothing, and the value is always defined.

The gathers index rows of an (N*H*W, C) view with one int64 index per sample, not per channel, so
the exported graph holds a Gather on axis 0 and never a channel-expanded index tensor.
"""

from __future__ import annotations

import torch


def gather_columns(x_nhwc: torch.Tensor, columns: torch.Tensor) -> torch.Tensor:
    """Pick columns of each image row.

    x_nhwc: [B, H, W, C]; columns: [B, H, W, K] integer indices in [0, W). Returns [B, H, W, K, C]
    with out[b, h, w, k] = x[b, h, columns[b, h, w, k]].
    """
    b, h, w, c = x_nhwc.shape
    k = columns.shape[-1]
    row_start = (torch.arange(b * h, device=x_nhwc.device) * w).view(b, h, 1, 1)
    flat_index = (columns + row_start).reshape(-1)
    picked = torch.index_select(x_nhwc.reshape(b * h * w, c), 0, flat_index)
    return picked.view(b, h, w, k, c)


def match_positions(disparity: torch.Tensor) -> torch.Tensor:
    """x - d for every pixel: where the left pixel x finds its match in the right image."""
    width = disparity.shape[-1]
    x = torch.arange(width, device=disparity.device, dtype=disparity.dtype)
    return x.view(1, 1, 1, width) - disparity


def warp_horizontal(image: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """Sample image [B, C, H, W] at (x - disparity, y) with linear interpolation; outside reads 0.

    disparity: [B, 1, H, W] in pixels of this resolution. Returns [B, C, H, W]. Used to warp the
    right view onto the left one.
    """
    width = image.shape[-1]
    position = match_positions(disparity)  # [B, 1, H, W]
    left_col = torch.floor(position)
    weight = (position - left_col).permute(0, 2, 3, 1)  # [B, H, W, 1]
    cols = torch.cat([left_col, left_col + 1], dim=1).permute(0, 2, 3, 1)  # [B, H, W, 2]
    inside = ((cols >= 0) & (cols <= width - 1)).to(image.dtype)
    cols = cols.clamp(0, width - 1).to(torch.int64)
    picked = gather_columns(image.permute(0, 2, 3, 1), cols)  # [B, H, W, 2, C]
    picked = picked * inside.unsqueeze(-1)
    out = picked[:, :, :, 0] * (1 - weight) + picked[:, :, :, 1] * weight  # [B, H, W, C]
    return out.permute(0, 3, 1, 2)
