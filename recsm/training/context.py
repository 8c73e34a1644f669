"""Temporal context as the runtime will feed it.

At run time SCS_1 receives the previous frame's *estimate*, not ground truth. Training mixes two
sources: the previous frame's ground truth degraded like an estimate (noise, blur, holes filled by
neighbours, a small misalignment), and the model's own previous output over short unrolled
sequences (see trainer.py), so that closed-loop use does not drift.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def degrade_disparity(disparity: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """[B,1,H,W] ground truth (dense) -> a plausible imperfect estimate of it, per sample."""
    b, _, h, w = disparity.shape
    out = disparity.clone()

    def rand(*shape):
        return torch.rand(*shape, generator=generator, device=disparity.device)

    # Blur (edges of an estimate are soft).
    kernel = int(1 + 2 * torch.randint(0, 3, (1,), generator=generator).item())
    if kernel > 1:
        out = F.avg_pool2d(F.pad(out, (kernel // 2,) * 4, mode="replicate"), kernel, 1)
    # Small horizontal / vertical misalignment, per sample.
    shifts = (rand(b, 2) * 4 - 2).round().long()
    out = torch.stack([torch.roll(o, shifts=(int(s[1]), int(s[0])), dims=(-2, -1)) for o, s in zip(out, shifts)])
    # Low-frequency error field plus pixel noise, scaled by disparity magnitude.
    coarse = F.interpolate(rand(b, 1, max(h // 32, 1), max(w // 32, 1)) - 0.5, size=(h, w), mode="bilinear", align_corners=False)
    out = out * (1 + 0.08 * coarse * rand(b, 1, 1, 1)) + (rand(b, 1, h, w) - 0.5) * 1.0 * rand(b, 1, 1, 1)
    # Holes: blocks replaced by a constant fill, as a lost region in a real estimate.
    for index in range(b):
        for _ in range(int(rand(1).item() * 4)):
            bh, bw = max(2, int(rand(1).item() * h / 4)), max(2, int(rand(1).item() * w / 4))
            y0, x0 = int(rand(1).item() * (h - bh)), int(rand(1).item() * (w - bw))
            out[index, :, y0 : y0 + bh, x0 : x0 + bw] = out[index].median()
    return out.clamp_min(0)
