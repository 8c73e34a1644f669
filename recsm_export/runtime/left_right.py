"""Left-right agreement: the confidence of the opt-in mode that runs the bundle a second time on the mirrored,
swapped pair (numpy only).

Mirroring both views and swapping them turns the right view into a left one: the same graphs then give the right
view's disparity, with a recurrent state of its own. Where a left pixel's disparity is right, the right view's
disparity at its match x - d says the same; where they disagree (occlusions, wrong matches of either pass) the
pixel is suspect whatever the photometric map said. The two cues are joined by a logistic model,

    confidence = sigmoid(w0 * logit(single-pass confidence) + w1 * log(FLOOR + |d_left - d_right(x - d_left)|) + w2)

whose weights were fitted on generated calibration clips (recsm/evaluation/confidence_families.py) and travel in
the bundle's manifest (model.config.analytic.left_right). It costs a second run of the graphs per frame.
"""

from __future__ import annotations

import numpy as np

FLOOR = 0.25  # px: below a quarter pixel the two passes agree as well as their rounding lets them
OUTSIDE = 1e3  # px: the difference of a pixel whose match lies outside the right view (nothing confirms it)


def left_right_difference(left_disparity: np.ndarray, right_disparity: np.ndarray) -> np.ndarray:
    """|d_left(x) - d_right(x - d_left(x))| per pixel (HxW float32 px), the right view's disparity read by linear
    interpolation along the row; OUTSIDE where x - d_left falls outside the view."""
    h, w = left_disparity.shape
    position = np.arange(w, dtype=np.float32)[None, :] - left_disparity
    x0 = np.floor(position)
    inside = (x0 >= 0) & (x0 <= w - 2)
    t = position - x0
    flat = np.clip(x0, 0, w - 2).astype(np.intp) + (np.arange(h, dtype=np.intp) * w)[:, None]
    plane = right_disparity.reshape(-1)
    sampled = plane.take(flat) * (1 - t) + plane.take(flat + 1) * t
    return np.where(inside, np.abs(left_disparity - sampled), OUTSIDE).astype(np.float32)


def left_right_confidence(confidence: np.ndarray, difference: np.ndarray, weights) -> np.ndarray:
    """The model above: `confidence` the single pass's (0..1), `difference` left_right_difference's, weights (w0, w1, w2)."""
    c = np.clip(confidence.astype(np.float64), 1e-6, 1 - 1e-6)
    z = weights[0] * np.log(c / (1 - c)) + weights[1] * np.log(FLOOR + difference) + weights[2]
    return (1 / (1 + np.exp(-z))).astype(np.float32)


def weights_of(model: dict) -> tuple[float, float, float] | None:
    """The manifest's left-right weights (its model table), None for bundles exported without them."""
    weights = model.get("config", {}).get("analytic", {}).get("left_right") if isinstance(model, dict) else None
    if isinstance(weights, (list, tuple)) and len(weights) == 3 and all(isinstance(v, (int, float)) and np.isfinite(v) for v in weights):
        return tuple(float(v) for v in weights)
    return None
