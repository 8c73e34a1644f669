import torch

import pytest

from recsm.correlation import lookup_border, residual_cost_volume, residual_offsets, row_correlation
from recsm.warp import warp_horizontal


def test_residual_cost_volume_equals_correlation_with_warped_features():
    torch.manual_seed(0)
    left, right = torch.randn(2, 6, 4, 20), torch.randn(2, 6, 4, 20)
    # Up to 8 px plus the radius: many candidates fall outside the image and must read as zero.
    disparity = torch.rand(2, 1, 4, 20) * 8
    disparity[0, 0, 0, :3] = torch.tensor([0.0, 2.0, 5.5])  # integer and half-step positions
    disparity[1, 0, 1, :2] = torch.tensor([-40.0, 90.0])  # far outside on both sides: all candidates zero
    radius = 3
    cost = residual_cost_volume(row_correlation(left, right, lookup_border(radius)), disparity, radius)
    assert cost.shape == (2, 2 * radius + 1, 4, 20)
    for j, r in enumerate(residual_offsets(radius).tolist()):
        expected = (left * warp_horizontal(right, disparity + r)).mean(1)
        torch.testing.assert_close(cost[:, j], expected, atol=1e-5, rtol=1e-5)


def test_row_correlation_pairs_pixels_of_the_same_row_only():
    left, right = torch.zeros(1, 2, 3, 5), torch.zeros(1, 2, 3, 5)
    left[0, :, 1, 4] = torch.tensor([1.0, 2.0])
    right[0, :, 1, 0] = torch.tensor([3.0, 1.0])
    right[0, :, 2, 0] = 7.0  # another row: must not show up
    volume = row_correlation(left, right)
    assert volume.shape == (1, 3, 5, 5)
    assert volume[0, 1, 4, 0].item() == 2.5  # (1*3 + 2*1) / 2 channels
    assert torch.count_nonzero(volume).item() == 1


def test_cost_volume_gradient_reaches_both_feature_maps():
    left = torch.randn(1, 4, 2, 12, requires_grad=True)
    right = torch.randn(1, 4, 2, 12, requires_grad=True)
    cost = residual_cost_volume(row_correlation(left, right, lookup_border(2)), torch.full((1, 1, 2, 12), 3.3), 2)
    cost.sum().backward()
    assert left.grad.abs().sum() > 0 and right.grad.abs().sum() > 0


def test_volume_border_pads_with_zero_columns_and_too_small_a_border_is_refused():
    left, right = torch.randn(1, 3, 2, 6), torch.randn(1, 3, 2, 6)
    padded = row_correlation(left, right, border=4)
    assert padded.shape == (1, 2, 6, 14)
    torch.testing.assert_close(padded[..., 4:10], row_correlation(left, right))
    assert torch.count_nonzero(padded[..., :4]) == 0 and torch.count_nonzero(padded[..., 10:]) == 0
    with pytest.raises(ValueError, match="border"):
        residual_cost_volume(row_correlation(left, right, border=3), torch.zeros(1, 1, 2, 6), 1)
