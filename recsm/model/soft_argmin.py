"""Soft-argmin: the expectation of candidate values under a softmax over the channel axis.

Written out (max, exp, two channel sums, one divide) instead of softmax-then-sum: ONNX Runtime's
CPU Softmax on axis 1 of an NCHW tensor transposes to the last axis and back, which cost more than
the branch's convolutions; the written-out form also divides a 1-channel map, not the whole volume.
"""

from __future__ import annotations

import torch


def soft_argmin(logits: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """logits [B, N, ...], values broadcastable to them -> [B, 1, ...] = sum over N of softmax(logits) * values.

    The values are fixed candidates ([1, N, 1, 1]: disparity offsets) or per pixel (the neighbours
    of a convex upsampling)."""
    weights = torch.exp(logits - logits.amax(dim=1, keepdim=True))
    return (weights * values).sum(dim=1, keepdim=True) / weights.sum(dim=1, keepdim=True)
