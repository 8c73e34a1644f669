"""Moving disparity maps between scales: values are in pixels, so they scale with the resolution.
(And space_to_depth, which moves an image's pixels into channels at a coarser scale without changing them.)

Upsampling is bilinear (align_corners=False, the edge pixel repeated at the border) written as what
it is for an integer factor f: every output pixel of phase (i, j) inside its f x f block is a fixed
weighting of the 3x3 coarse neighbourhood. So it runs as one 3x3 convolution with f*f fixed output
channels at the coarse scale and a DepthToSpace (pixel shuffle). That is the same function as
F.interpolate to float rounding, but ONNX Runtime's CPU provider otherwise runs a Resize that
follows a convolution in its blocked layout, padded to 16 channels: a 1-channel disparity was
upsampled 16 times over at full resolution, and then reordered back.
"""

from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F


def downsample_disparity(disparity: torch.Tensor, factor: int) -> torch.Tensor:
    """Average-pool by `factor` and divide the values by it. factor 1 returns the input."""
    if factor == 1:
        return disparity
    return F.avg_pool2d(disparity, factor) / factor


def _bilinear_taps(factor: int) -> list[list[float]]:
    """[f][3]: weights of the coarse neighbours (i-1, i, i+1) for each output phase along one axis."""
    taps = []
    for phase in range(factor):
        # Source coordinate of output pixel f*i + phase, relative to coarse pixel i.
        offset = (phase + 0.5) / factor - 0.5
        taps.append([-offset, 1 + offset, 0.0] if offset < 0 else [0.0, 1 - offset, offset])
    return taps


@lru_cache(maxsize=None)
def bilinear_phase_kernel(factor: int, scale: float = 1.0) -> torch.Tensor:
    """[f*f, 1, 3, 3] conv weights: output channel i*f + j is row phase i, column phase j (pixel_shuffle order).

    Built from Python numbers, so a traced graph holds it as one constant."""
    taps = _bilinear_taps(factor)
    kernel = [[[[scale * taps[i][dy] * taps[j][dx] for dx in range(3)] for dy in range(3)]] for i in range(factor) for j in range(factor)]
    return torch.tensor(kernel, dtype=torch.float32)


def _fixed_filter_3x3(x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """A fixed [K, 1, 3, 3] filter over the edge-repeated neighbourhood of a [B, 1, H, W] map."""
    return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), kernel.to(x))


def upsample_bilinear(x: torch.Tensor, factor: int, scale: float = 1.0) -> torch.Tensor:
    """scale * F.interpolate(x, scale_factor=factor, mode="bilinear", align_corners=False) for [B, 1, H, W]."""
    return F.pixel_shuffle(_fixed_filter_3x3(x, bilinear_phase_kernel(factor, scale)), factor)


@lru_cache(maxsize=None)
def _pooled_upsample_kernel(factor: int) -> torch.Tensor:
    """[1, 1, 3, 3]: the phase taps averaged over the f phases, outer product with itself."""
    taps = _bilinear_taps(factor)
    mean = [sum(row[i] for row in taps) / factor for i in range(3)]
    return torch.tensor([[[[a * b for b in mean] for a in mean]]], dtype=torch.float32)


def pooled_upsample(disparity: torch.Tensor, factor: int) -> torch.Tensor:
    """downsample_disparity(upsample_disparity(d, f), f) without leaving the coarse scale.

    Averaging the f x f phases of a bilinear upsampling gives one fixed 3x3 filter at the coarse
    scale ([1/8, 3/4, 1/8] in each direction for f = 2 and 4), and the value scalings cancel."""
    if factor == 1:
        return disparity
    return _fixed_filter_3x3(disparity, _pooled_upsample_kernel(factor))


def upsample_disparity(disparity: torch.Tensor, factor: int) -> torch.Tensor:
    """Bilinear upsampling by `factor`, values multiplied by it. factor 1 returns the input."""
    if factor == 1:
        return disparity
    return upsample_bilinear(disparity, factor, scale=float(factor))


@lru_cache(maxsize=None)
def _space_to_depth_kernel(channels: int, factor: int, scale: float = 1.0) -> torch.Tensor:
    """[C*f*f, C, f, f] one-hot weights (times scale): output channel c*f*f + i*f + j reads channel c at row i, column j.
    Python numbers, like bilinear_phase_kernel, so the int8 export sees a constant and keeps the convolution fp32."""
    kernel = [[[[scale if o == (c * factor + i) * factor + j else 0.0 for j in range(factor)] for i in range(factor)] for c in range(channels)]
              for o in range(channels * factor * factor)]
    return torch.tensor(kernel, dtype=torch.float32)


def space_to_depth(x: torch.Tensor, factor: int, scale: float = 1.0) -> torch.Tensor:
    """F.pixel_unshuffle(x, factor) as a strided convolution with one-hot weights: bit-exact in fp32 (not under
    TF32 or bf16, which round the inputs; sizes must be multiples of factor, which the model checks). pixel_unshuffle
    exports as a 6-D Transpose: 5.5 ms for a 384x1248 image on ONNX Runtime's CPU provider, 2 threads, this
    convolution about 1 ms. `scale` multiplies the result for free (the one-hot weights carry it)."""
    return F.conv2d(x, _space_to_depth_kernel(x.shape[1], factor, float(scale)).to(x), stride=factor)
