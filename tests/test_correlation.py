import pytest
import torch

from recsm.model.correlation import CorrelationBand, choose_tile, residual_cost_volume, residual_offsets, row_correlation
from recsm.model.warp import warp_horizontal


def _expected(left, right, disparity, radius):
    return [(left * warp_horizontal(right, disparity + r)).mean(1) for r in residual_offsets(radius).tolist()]


@pytest.mark.parametrize("tiled", [True, False])
def test_residual_cost_volume_equals_correlation_with_warped_features(tiled):
    torch.manual_seed(0)
    left, right = torch.randn(2, 6, 4, 60), torch.randn(2, 6, 4, 60)
    band = CorrelationBand(lowest=-3, highest=10, radius=3)
    volume = row_correlation(left, right, band, tiled)
    assert (volume.tile < 60) == tiled  # several tiles, or one window the whole row
    # Up to 10 px plus the radius: near the left edge many candidates fall outside the image and read zero.
    disparity = torch.rand(2, 1, 4, 60) * 10
    disparity[0, 0, 0, :4] = torch.tensor([0.0, 2.0, 5.5, -3.0])  # integer and half-step positions, the band's low edge
    cost = residual_cost_volume(volume, disparity, 2)
    assert cost.shape == (2, 5, 4, 60)
    for j, expected in enumerate(_expected(left, right, disparity, 2)):
        torch.testing.assert_close(cost[:, j], expected, atol=1e-5, rtol=1e-5)


def test_a_disparity_beyond_the_band_is_looked_up_at_the_band_edge():
    left, right = torch.randn(1, 3, 2, 40), torch.randn(1, 3, 2, 40)
    band = CorrelationBand(lowest=-2, highest=8, radius=2)
    volume = row_correlation(left, right, band)
    far, edge = torch.full((1, 1, 2, 40), 30.0), torch.full((1, 1, 2, 40), 8.0)
    torch.testing.assert_close(residual_cost_volume(volume, far, 2), residual_cost_volume(volume, edge, 2))


def test_tiles_divide_the_width_and_a_radius_wider_than_the_band_is_refused():
    band = CorrelationBand(lowest=-16, highest=64, radius=16)
    for width in (312, 624, 78, 32, 7):
        assert width % choose_tile(width, band) == 0
    volume = row_correlation(torch.randn(1, 3, 2, 12), torch.randn(1, 3, 2, 12), CorrelationBand(-1, 4, 1))
    with pytest.raises(ValueError, match="wider than the volume's band"):
        residual_cost_volume(volume, torch.zeros(1, 1, 2, 12), 2)


def test_cost_volume_gradient_reaches_both_feature_maps():
    left = torch.randn(1, 4, 2, 12, requires_grad=True)
    right = torch.randn(1, 4, 2, 12, requires_grad=True)
    cost = residual_cost_volume(row_correlation(left, right, CorrelationBand(-2, 6, 2)), torch.full((1, 1, 2, 12), 3.3), 2)
    cost.sum().backward()
    assert left.grad.abs().sum() > 0 and right.grad.abs().sum() > 0
