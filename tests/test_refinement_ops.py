import pytest
import torch
import torch.nn.functional as F

from recsm.model.convex_upsample import ConvexUpsampler, colour_distances, match_costs, neighbours_3x3
from recsm.model.resample import downsample_disparity, pooled_upsample, space_to_depth, upsample_disparity
from recsm.model.soft_argmin import soft_argmin
from recsm.model.warp import warp_horizontal


def test_soft_argmin_is_the_softmax_expectation_even_for_huge_logits():
    torch.manual_seed(0)
    logits = torch.randn(2, 7, 3, 5) * 4
    values = torch.arange(7.0).view(1, 7, 1, 1)
    expected = (torch.softmax(logits, 1) * values).sum(1, keepdim=True)
    torch.testing.assert_close(soft_argmin(logits, values), expected)
    assert torch.isfinite(soft_argmin(logits + 1e4, values)).all()  # exp would overflow without the max


def test_convex_upsampling_scales_values_and_can_keep_an_edge_sharp():
    up = ConvexUpsampler(feature_channels=3, factor=4)
    coarse = torch.zeros(1, 1, 4, 6)
    coarse[..., 3:] = 10.0  # an edge between coarse columns 2 and 3
    with torch.no_grad():
        up.mask.weight.zero_()
        up.mask.bias.zero_()
        flat = up(torch.full((1, 1, 4, 6), 2.5), torch.zeros(1, 3, 4, 6))
        torch.testing.assert_close(flat, torch.full((1, 1, 16, 24), 10.0))  # 2.5 coarse px = 10 full-res px
        # Weight only the centre neighbour (index 4 of the 3x3): nearest-neighbour upsampling, a step edge.
        up.mask.bias.view(9, 16)[4] = 50.0
        sharp = up(coarse, torch.zeros(1, 3, 4, 6))[0, 0, 0]
    assert sharp[:12].abs().max() < 1e-3 and (sharp[12:] - 40.0).abs().max() < 1e-3


def test_colour_distances_put_the_depth_edge_where_the_image_edge_lies_inside_a_cell():
    up = ConvexUpsampler(feature_channels=3, factor=4)
    with torch.no_grad():
        up.mask.weight.zero_()
        up.mask.bias.zero_()
    coarse = torch.zeros(1, 1, 4, 6)
    coarse[..., 3:] = 10.0  # a depth edge between coarse columns 2 and 3 (full-resolution columns 11 | 12)
    image = torch.zeros(1, 3, 16, 24)
    image[..., 11:] = 1.0  # the image's edge one pixel earlier, inside coarse column 2 (columns 8..11)
    features = torch.zeros(1, 3, 4, 6)
    with torch.no_grad():
        guided = up(coarse, features, -50.0 * colour_distances(space_to_depth(image, 4), F.avg_pool2d(image, 4), 4))[0, 0, 0]
        blurred = up(coarse, features)[0, 0, 0]
    assert guided[:11].abs().max() < 0.1 and (guided[11:] - 40.0).abs().max() < 0.1
    assert 10.0 < blurred[11] < 20.0  # without guidance: the box filter's third of the far side


def test_match_costs_let_each_pixel_of_a_cell_on_a_depth_edge_take_the_side_the_right_view_confirms():
    up = ConvexUpsampler(feature_channels=3, factor=4)
    with torch.no_grad():
        up.mask.weight.zero_()
        up.mask.bias.zero_()
    torch.manual_seed(0)
    # A textured right view, constant in 2x2 blocks so that the half-resolution images match exactly, and a left
    # view made from it: background 4 px, foreground 8 px from full-resolution column 14, inside coarse column 3.
    right = torch.rand(1, 3, 8, 16).repeat_interleave(2, -1).repeat_interleave(2, -2)
    truth = torch.full((1, 1, 16, 32), 4.0)
    truth[..., 14:] = 8.0
    left = warp_horizontal(right, truth)
    coarse = torch.full((1, 1, 4, 8), 1.0)  # coarse pixels: 4 px / 4
    coarse[..., 3:] = 2.0  # the cell on the edge says foreground for all four of its columns
    features = torch.zeros(1, 3, 4, 8)
    with torch.no_grad():
        costs = match_costs(coarse, F.avg_pool2d(left, 2), F.avg_pool2d(right, 2), factor=4, sub=2, weight=50.0, window=1)
        matched = up(coarse, features, costs)[0, 0, 0]
        blurred = up(coarse, features)[0, 0, 0]
    assert costs.shape == (1, 9 * 16, 4, 8)
    torch.testing.assert_close(matched[8:16], truth[0, 0, 0, 8:16], atol=0.05, rtol=0)
    assert (blurred[12:14] - 4.0).abs().min() > 1.0  # without the term: a mixture of both sides
    with pytest.raises(ValueError, match="the matching scale must divide the upsampling factor, got sub=3 and factor=4"):
        match_costs(coarse, F.avg_pool2d(left, 2), F.avg_pool2d(right, 2), factor=4, sub=3, weight=1.0)
    with pytest.raises(ValueError, match=r"left and right must both be \[1, C, 8, 16\]"):
        match_costs(coarse, left, right, factor=4, sub=2, weight=1.0)


@pytest.mark.slow
def test_match_costs_equal_a_pixel_by_pixel_reading_of_their_definition():
    torch.manual_seed(1)
    b, h, w, factor, sub, weight = 2, 3, 5, 4, 2, 3.0
    disparity = torch.rand(b, 1, h, w) * 6 - 1  # fractional, some below 0 and past the left border
    left, right = torch.rand(b, 3, sub * h, sub * w), torch.rand(b, 3, sub * h, sub * w)
    got = match_costs(disparity, left, right, factor, sub, weight, window=3)
    H, W = sub * h, sub * w

    def cost(batch, n, y, x):  # box 3x3 (no padding) of each pixel's own neighbour n, sampled linearly between columns
        total, count = 0.0, 0
        for yy in range(max(y - 1, 0), min(y + 2, H)):
            for xx in range(max(x - 1, 0), min(x + 2, W)):
                cy, cx = min(max(yy // sub + n // 3 - 1, 0), h - 1), min(max(xx // sub + n % 3 - 1, 0), w - 1)
                position = min(max(xx - float(disparity[batch, 0, cy, cx]) * sub, 0), W - 1)
                column, fraction = int(position), position - int(position)
                sampled = (1 - fraction) * right[batch, :, yy, column] + fraction * right[batch, :, yy, min(column + 1, W - 1)]
                total += float((left[batch, :, yy, xx] - sampled).abs().mean())
                count += 1
        return -weight * total / count

    expected = torch.zeros_like(got)
    for batch in range(b):
        for n in range(9):
            for i in range(factor):
                for j in range(factor):
                    for cy in range(h):
                        for cx in range(w):
                            pixel = ((cy * factor + i) * sub // factor, (cx * factor + j) * sub // factor)
                            expected[batch, n * factor * factor + i * factor + j, cy, cx] = cost(batch, n, *pixel)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_match_costs_move_continuously_with_the_disparity():
    """A rounding-sized change of the estimate (another runtime's last bit) changes the costs by as little: no
    pixel switches to another column of the right view. Disparities sit at whole and half matching pixels,
    where a nearest column or a floor would jump."""
    torch.manual_seed(2)
    left, right = torch.rand(1, 3, 8, 16) * 4, torch.rand(1, 3, 8, 16) * 4
    for position in (1.0, 1.5, 2.0):
        disparity = torch.full((1, 1, 4, 8), position / 2)  # matching pixels are half the coarse ones (sub=2)
        costs = [match_costs(disparity + offset, left, right, factor=4, sub=2, weight=32.0) for offset in (-1e-5, 0.0, 1e-5)]
        assert max((costs[0] - costs[1]).abs().max(), (costs[2] - costs[1]).abs().max()) < 1e-2


def test_space_to_depth_is_pixel_unshuffle():
    x = torch.randn(2, 3, 8, 12)
    torch.testing.assert_close(space_to_depth(x, 4), F.pixel_unshuffle(x, 4), rtol=0, atol=0)


def test_neighbours_are_replicated_at_the_border():
    x = torch.arange(6.0).view(1, 1, 2, 3)
    n = neighbours_3x3(x)
    assert n.shape == (1, 9, 2, 3)
    assert n[0, 4].equal(x[0, 0])  # centre
    assert n[0, 0, 0, 0].item() == 0.0 and n[0, 8, 1, 2].item() == 5.0  # corners clamp to the image


@pytest.mark.parametrize("factor", [2, 4, 16])
def test_upsample_disparity_is_bilinear_interpolation_times_the_factor(factor):
    disparity = torch.rand(2, 1, 5, 7) * 40
    expected = F.interpolate(disparity, scale_factor=factor, mode="bilinear", align_corners=False) * factor
    torch.testing.assert_close(upsample_disparity(disparity, factor), expected, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("factor", [2, 4])
def test_pooled_upsample_equals_pooling_the_upsampled_map(factor):
    disparity = torch.rand(1, 1, 6, 9) * 40
    expected = downsample_disparity(upsample_disparity(disparity, factor), factor)
    torch.testing.assert_close(pooled_upsample(disparity, factor), expected, rtol=1e-5, atol=1e-4)
