"""The photometric error of a disparity: how well the right view, warped by it, matches the left. numpy only."""

from __future__ import annotations

import numpy as np


MIN_INSIDE = 0.25  # the share of pixels whose match lies inside the image below which a disparity is not judged


def photometric_error(left: np.ndarray, right: np.ndarray, disparity: np.ndarray) -> float:
    """Mean |left - right warped by disparity| (8-bit levels) over pixels whose match is inside; infinite when under
    MIN_INSIDE of them are (a disparity out of the frame's range).

    Evaluated on every second row and column: a quarter of the cost, the same signal."""
    l, r, d = left[0, :, ::2, ::2], right[0, :, ::2], disparity[0, 0, ::2, ::2]
    w = right.shape[-1]
    h = d.shape[0]
    position = np.arange(0, w, 2, dtype=np.float32)[None, :] - d
    x0 = np.floor(position)
    frac = position - x0
    inside = (x0 >= 0) & (x0 + 1 <= w - 1)
    if inside.mean() < MIN_INSIDE:  # too few matches to judge by: no evidence, which the policy treats as lost track
        return float("inf")
    x0 = np.clip(x0, 0, w - 2).astype(np.intp)
    # Flat indices into each channel's plane of the rows read: one take per neighbour (half the time of
    # indexing by rows and columns).
    flat = x0 + (np.arange(h, dtype=np.intp) * w)[:, None]
    planes = r.reshape(r.shape[0], -1)
    warped = planes.take(flat, axis=1) * (1 - frac) + planes.take(flat + 1, axis=1) * frac
    return float(np.abs(l - warped).mean(axis=0)[inside].mean())
