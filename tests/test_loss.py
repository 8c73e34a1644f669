import torch
import torch.nn.functional as F

from recsm import RecSMConfig
from recsm.model.network import Intermediates, SCSOutput
from recsm.training.loss import recsm_loss


def _outputs(pred: torch.Tensor) -> Intermediates:
    branches = {name: pred for name in ("small", "medium", "large")}
    return Intermediates(scs=[SCSOutput(branches=branches, mrem=pred, dom=pred)])


def _scene():
    gt = torch.full((1, 1, 8, 16), 20.0)
    valid = torch.ones_like(gt, dtype=torch.bool)
    valid[..., :4] = False  # the left border's band: seen by the left camera only, true disparity known
    gt[..., 0, 8] = 0.0  # a hole in the ground truth (unknown disparity), as KITTI's sparse maps have
    valid[..., 0, 8] = False
    return gt, valid


def test_without_occluded_weight_the_loss_is_the_mean_over_valid_pixels_only():
    cfg = RecSMConfig.preset("tiny", num_scs=1)
    gt, valid = _scene()
    pred = gt + 3.0
    expected = F.smooth_l1_loss(pred[valid], gt[valid])
    weights = sum(cfg.branch_loss_weights) + cfg.dom_loss_weight
    assert torch.allclose(recsm_loss(cfg, _outputs(pred), gt, valid), cfg.scs_weight(0) * weights * expected)
    wrong_band = pred.clone()
    wrong_band[..., :4] = 0.0  # what an unsupervised model leaves at the left border
    assert torch.allclose(recsm_loss(cfg, _outputs(wrong_band), gt, valid), recsm_loss(cfg, _outputs(pred), gt, valid))


def test_occluded_weight_supervises_the_band_but_never_unknown_pixels():
    cfg = RecSMConfig.preset("tiny", num_scs=1)
    gt, valid = _scene()
    right = gt.clone()
    wrong_band = gt.clone()
    wrong_band[..., :4] = 0.0
    wrong_hole = gt.clone()
    wrong_hole[..., 0, 8] = 150.0
    loss = lambda pred: recsm_loss(cfg, _outputs(pred), gt, valid, occluded_weight=1.0)  # noqa: E731
    assert loss(wrong_band) > loss(right) + 1.0
    assert torch.allclose(loss(wrong_hole), loss(right))
    # A band pixel counts as much as a valid one at weight 1, and less below it.
    half = recsm_loss(cfg, _outputs(wrong_band), gt, valid, occluded_weight=0.5)
    assert loss(right) < half < loss(wrong_band)


def test_where_the_shown_output_differs_from_the_state_both_are_supervised_half_each():
    cfg = RecSMConfig.preset("tiny", num_scs=1)
    gt, valid = _scene()
    state, shown = gt + 3.0, gt + 1.0  # errors past smooth-L1's knee: 2.5 and 0.5 per pixel
    branches = {name: gt for name in ("small", "medium", "large")}  # exact: only the DOM output counts

    def loss(shown_output):
        return recsm_loss(cfg, Intermediates(scs=[SCSOutput(branches=branches, mrem=gt, dom=state, shown=shown_output)]), gt, valid)

    assert torch.allclose(loss(None), cfg.scs_weight(0) * cfg.dom_loss_weight * torch.tensor(2.5))
    assert torch.allclose(loss(shown), cfg.scs_weight(0) * cfg.dom_loss_weight * torch.tensor(1.5))
