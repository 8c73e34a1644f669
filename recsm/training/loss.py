"""Training loss (paper section 4.2): per SCS, 0.5*L_small + 0.7*L_medium + 0.9*L_large plus the DOM
output (state and shown output averaged where the photometric term makes them differ); total =
sum_i lambda_i * loss_i. Every term is a smooth-L1 at full resolution over valid pixels, and
optionally over the occluded ones too.

Occluded pixels (seen by the left camera only, the band at the left border included) have a true
disparity in the generators (the left view's nearest surface) and in real ground truth such as
Middlebury's, so a user's camera is scored there; a model never supervised there leaves them at
whatever the cost volume's padding suggests (near 0 at the left border)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from recsm.model.config import BRANCH_NAMES, RecSMConfig
from recsm.model.network import Intermediates


def weighted_smooth_l1(pred: torch.Tensor, gt: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """sum(weight * smooth_l1) / sum(weight); gt may hold anything where weight is 0."""
    total = weight.sum()
    if total == 0:
        return pred.sum() * 0.0
    gt = torch.where(weight > 0, gt, pred.detach())
    return (weight * F.smooth_l1_loss(pred, gt, reduction="none")).sum() / total


def recsm_loss(cfg: RecSMConfig, out: Intermediates, gt: torch.Tensor, valid: torch.Tensor, keyframe_weight: float = 0.5,
               occluded_weight: float = 0.0) -> torch.Tensor:
    """gt [B,1,H,W] px, valid [B,1,H,W] bool. Includes the keyframe head's coarse estimate if present.

    occluded_weight > 0 also supervises pixels with a known disparity (gt > 0) that are not valid,
    each with that weight relative to a valid pixel."""
    usable = (gt < cfg.max_disparity) & torch.isfinite(gt)
    valid = valid & usable
    weight = valid.float()
    if occluded_weight > 0:
        weight = weight + occluded_weight * ((gt > 0) & usable & ~valid).float()

    def term(pred: torch.Tensor) -> torch.Tensor:
        return weighted_smooth_l1(pred, gt, weight)

    total = gt.new_zeros(())
    for index, stage in enumerate(out.scs):
        loss_i = sum(
            w * term(stage.branches[name])
            for w, name in zip(cfg.branch_loss_weights, BRANCH_NAMES)
            if name in stage.branches
        )
        # The DOM output as the state the next frame takes and, where they differ, as a user sees it: half each.
        dom = term(stage.dom) if stage.shown is None else 0.5 * (term(stage.dom) + term(stage.shown))
        loss_i = loss_i + cfg.dom_loss_weight * dom
        total = total + cfg.scs_weight(index) * loss_i
    if out.keyframe is not None:
        total = total + keyframe_weight * term(out.keyframe)
    return total
