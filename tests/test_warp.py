import numpy as np
import torch

from recsm.model.warp import warp_horizontal


def numpy_warp(image: np.ndarray, disparity: np.ndarray) -> np.ndarray:
    """Independent reference: per row np.interp with zero padding outside [0, W-1]."""
    c, h, w = image.shape
    out = np.zeros_like(image)
    xs = np.arange(-1, w + 1)
    for y in range(h):
        for ch in range(c):
            row = np.concatenate([[0.0], image[ch, y], [0.0]])
            out[ch, y] = np.interp(np.arange(w) - disparity[y], xs, row, left=0.0, right=0.0)
    return out


def test_warp_matches_numpy_reference_including_outside_samples():
    rng = np.random.default_rng(0)
    image = rng.random((3, 5, 17)).astype(np.float32)
    # Disparities from -3 to 20 px: many samples fall left of 0 or right of W-1.
    disparity = rng.uniform(-3, 20, (5, 17)).astype(np.float32)
    disparity[0, :4] = [0.0, 1.0, 16.5, 17.0]  # exact integers and a half step at the border
    got = warp_horizontal(torch.from_numpy(image)[None], torch.from_numpy(disparity)[None, None])[0].numpy()
    np.testing.assert_allclose(got, numpy_warp(image, disparity), atol=1e-6)


def test_warp_far_outside_is_zero_and_integer_shift_is_exact():
    image = torch.arange(10, dtype=torch.float32).view(1, 1, 1, 10)
    far = warp_horizontal(image, torch.full((1, 1, 1, 10), 50.0))
    assert torch.all(far == 0)
    shifted = warp_horizontal(image, torch.full((1, 1, 1, 10), 2.0))
    assert shifted[0, 0, 0].tolist() == [0, 0, 0, 1, 2, 3, 4, 5, 6, 7]
