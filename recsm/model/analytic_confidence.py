"""The analytic confidence: how well the right view confirms the shown disparity, and how smooth it is there.

    e = box(mean_c |left - right warped by d|)      the photometric error, 8-bit levels
    g = box(|d(x+1) - d(x)| + |d(y+1) - d(y)|)      the disparity's gradient magnitude, pixels
    score = e / photometric_scale + g / gradient_scale
    confidence = sigmoid(logit_offset + logit_scale * log(SCORE_FLOOR + score)
                         [+ frame_logit_scale * the frame's mean of log(SCORE_FLOOR + score)])

On real video the wrong pixels of a recursive estimate are where the right view disagrees (a wrong match,
an occlusion, a match outside the view: the warp reads 0 there) or where the disparity jumps (depth edges,
where the upsampler and the recursion lag). The learned head (confidence.py) ranked generated clips made of
what it trained on well, but real ones and clips painted with textures it never saw worse than this map
(docs/experiments.md, confidence-families, -unseen-parts), so this map is both the shipped confidence and the
floor any learned design must beat on every held-out family of generated clips.

Everything runs at full resolution on the graph's own inputs: a warp (two GatherElements on zero-padded views), one
box filter of the scaled sum (an AveragePool, border pixels averaged over the window's inside) and a few
elementwise operations. The scales are either fixed (measured on generated calibration clips) or the frame's own
means (`normalise="frame"`); the logit's scale and offset are Platt scaling, fitted on generated clips, so the
probability means what it says.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .warp import match_positions

SCORE_FLOOR = 0.05  # keeps log() finite where the view confirms a flat disparity exactly


@dataclass(frozen=True)
class AnalyticConfidenceConfig:
    window: int = 7  # side of the box filters, odd
    normalise: str = "fixed"  # "fixed": the scales below; "frame": each term divided by its mean over the frame
    photometric_scale: float = 8.0  # 8-bit levels
    gradient_scale: float = 1.0  # pixels
    logit_scale: float = -1.0  # Platt scaling of log(SCORE_FLOOR + score)
    logit_offset: float = 1.0
    # The frame's base rate: the logit also moves by this times the frame's mean of log(SCORE_FLOOR + score), so a
    # frame that matches worse overall is less confident everywhere (0: Platt scaling alone)
    frame_logit_scale: float = 0.0
    # The opt-in left-right mode's logistic weights (recsm_export/runtime/left_right.py), fitted beside the map; the
    # graphs never use them: the runtime reads them from the manifest. None: not fitted.
    left_right: tuple[float, float, float] | None = None
    # The keyframe policy's confidence drop for this map (runtime/keyframe_policy.py), derived on generated dev clips
    # by the lost-track-signal rule (docs/experiments.md, confidence-drop); the runtime reads it from the manifest.
    lost_track_drop: float = 1.009

    def __post_init__(self) -> None:
        if not isinstance(self.window, int) or self.window < 1 or self.window % 2 == 0:
            raise ValueError(f"analytic confidence window must be an odd int >= 1, got {self.window!r}")
        if self.normalise not in ("fixed", "frame"):
            raise ValueError(f"analytic confidence normalise must be 'fixed' or 'frame', got {self.normalise!r}")
        if not (self.photometric_scale > 0 and self.gradient_scale > 0):
            raise ValueError("analytic confidence scales must be > 0")
        if not self.logit_scale < 0:
            raise ValueError(f"analytic confidence logit_scale must be < 0 (a larger score is less confident), got {self.logit_scale}")
        if not self.lost_track_drop >= 1:
            raise ValueError(f"analytic confidence lost_track_drop must be >= 1 (a fall of the mean confidence), got {self.lost_track_drop}")
        if self.left_right is not None:
            object.__setattr__(self, "left_right", tuple(float(v) for v in self.left_right))  # JSON gives a list
            if len(self.left_right) != 3:
                raise ValueError(f"analytic confidence left_right must be three weights, got {self.left_right}")


def box_filter(x: torch.Tensor, window: int) -> torch.Tensor:
    """Mean over a window x window box, border pixels over the part inside the image: one AveragePool, the same values as
    two 1-D pools, which ONNX Runtime ran in 1.0 ms against their 1.6 ms on one 384x1248 map (CPU, 2 threads)."""
    if window == 1:
        return x
    return F.avg_pool2d(x, window, stride=1, padding=window // 2, count_include_pad=False)


def warp_image_horizontal(image: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """warp.warp_horizontal's values (linear along the row, outside reads 0) for a few-channel image, by GatherElements
    along the width: at full resolution on 3 channels it runs in about 0.6x the time of the network's row gather, which
    is laid out for feature maps of many channels (and needs two transposes of the image here).

    The image is padded with zero columns so that one index serves both neighbours and nothing outside the view needs
    a mask: column c of the first padding is image column c - 2, of the second c - 1, and every match beyond the view
    is clamped onto the zeros. The same values as masking, bit for bit, with one index tensor expanded instead of two.
    """
    b, c, h, w = image.shape
    position = match_positions(disparity)
    left_column = torch.floor(position)
    weight = position - left_column
    index = (left_column.clamp(-2, w) + 2).to(torch.int64).expand(b, c, h, w)
    left_sample = torch.gather(F.pad(image, (2, 1)), 3, index)
    right_sample = torch.gather(F.pad(image, (1, 2)), 3, index)
    return left_sample * (1 - weight) + right_sample * weight


def photometric_error(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor) -> torch.Tensor:
    """mean_c |left - right warped by disparity| [B, 1, H, W]; the channels summed by slices, which ONNX Runtime runs
    in about a third of the time of a ReduceMean over a 3-channel axis."""
    difference = (left - warp_image_horizontal(right, disparity)).abs()
    total = difference[:, :1]
    for channel in range(1, difference.shape[1]):
        total = total + difference[:, channel:channel + 1]
    return total * (1.0 / difference.shape[1])


def disparity_gradient(disparity: torch.Tensor) -> torch.Tensor:
    """|d(x+1) - d(x)| + |d(y+1) - d(y)| [B, 1, H, W], 0 across the last column and row."""
    padded = F.pad(disparity, (0, 1, 0, 1), mode="replicate")
    return (padded[:, :, :-1, 1:] - disparity).abs() + (padded[:, :, 1:, :-1] - disparity).abs()


def analytic_terms(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(e, g) [B, 1, H, W]: left/right RGB 0..255, disparity [B, 1, H, W] px of the left view."""
    return box_filter(photometric_error(left, right, disparity), window), box_filter(disparity_gradient(disparity), window)


def analytic_score(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, cfg: AnalyticConfidenceConfig) -> torch.Tensor:
    if cfg.normalise == "frame":
        # The frame's own means (a tiny floor: a flat frame has no gradient at all)
        e, g = analytic_terms(left, right, disparity, cfg.window)
        return e / e.mean(dim=(2, 3), keepdim=True).clamp_min(1e-3) + g / g.mean(dim=(2, 3), keepdim=True).clamp_min(1e-3)
    # The box filter is linear, so the scaled terms are added first and filtered once: half the pooling
    scaled = photometric_error(left, right, disparity) * (1.0 / cfg.photometric_scale) + disparity_gradient(disparity) * (1.0 / cfg.gradient_scale)
    return box_filter(scaled, cfg.window)


def score_logit(score: torch.Tensor, cfg: AnalyticConfidenceConfig) -> torch.Tensor:
    log_score = torch.log(SCORE_FLOOR + score)
    logit = cfg.logit_offset + cfg.logit_scale * log_score
    if cfg.frame_logit_scale:
        logit = logit + cfg.frame_logit_scale * log_score.mean(dim=(2, 3), keepdim=True)
    return logit


def analytic_confidence(left: torch.Tensor, right: torch.Tensor, disparity: torch.Tensor, cfg: AnalyticConfidenceConfig) -> torch.Tensor:
    """[B, 1, H, W] in 0..1: the probability that `disparity` is within KITTI's rule, by the map above."""
    return torch.sigmoid(score_logit(analytic_score(left, right, disparity, cfg), cfg))
