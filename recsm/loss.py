"""Training loss (paper section 4.2): per SCS, 0.5*L_small + 0.7*L_medium + 0.9*L_large plus the DOM
output; total = sum_i lambda_i * loss_i. Every term is a smooth-L1 at full resolution over valid
pixels."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .config import BRANCH_NAMES, RecSMConfig
from .model import Intermediates


def masked_smooth_l1(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    count = valid.sum()
    if count == 0:
        return pred.sum() * 0.0  # keeps the graph; no valid pixel contributes nothing
    return F.smooth_l1_loss(pred[valid], gt[valid], reduction="sum") / count


def recsm_loss(cfg: RecSMConfig, out: Intermediates, gt: torch.Tensor, valid: torch.Tensor, keyframe_weight: float = 0.5) -> torch.Tensor:
    """gt [B,1,H,W] px, valid [B,1,H,W] bool. Includes the keyframe head's coarse estimate if present."""
    valid = valid & (gt < cfg.max_disparity) & torch.isfinite(gt)
    total = gt.new_zeros(())
    for index, stage in enumerate(out.scs):
        loss_i = sum(
            w * masked_smooth_l1(stage.branches[name], gt, valid)
            for w, name in zip(cfg.branch_loss_weights, BRANCH_NAMES)
            if name in stage.branches
        )
        loss_i = loss_i + cfg.dom_loss_weight * masked_smooth_l1(stage.dom, gt, valid)
        total = total + cfg.scs_weight(index) * loss_i
    if out.keyframe is not None:
        total = total + keyframe_weight * masked_smooth_l1(out.keyframe, gt, valid)
    return total
