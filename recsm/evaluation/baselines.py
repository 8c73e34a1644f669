"""Reference methods the model is judged against: OpenCV's StereoSGBM and "copy the previous"."""

from __future__ import annotations

import math

import cv2
import numpy as np


def sgbm_matcher(max_disparity: float, block_size: int = 5) -> cv2.StereoSGBM:
    """StereoSGBM tuned as commonly recommended: 3-way mode, numDisparities a multiple of 16 that
    covers the range, P1 = 8*3*b^2, P2 = 32*3*b^2."""
    num = max(16, int(math.ceil(max_disparity / 16.0)) * 16)
    return cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num,
        blockSize=block_size,
        P1=8 * 3 * block_size**2,
        P2=32 * 3 * block_size**2,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def sgbm_for_width(width: int) -> cv2.StereoSGBM:
    """The real-clip protocol's matcher: 128 disparities where an image `width` px wide allows them."""
    return sgbm_matcher(min(128.0, 16.0 * ((width - 1) // 16 - 1)))


def sgbm_disparity(matcher: cv2.StereoSGBM, left_rgb: np.ndarray, right_rgb: np.ndarray) -> np.ndarray:
    """HxW float32 px; holes (no match) are 0, which the metrics count as errors."""
    raw = matcher.compute(cv2.cvtColor(left_rgb, cv2.COLOR_RGB2BGR), cv2.cvtColor(right_rgb, cv2.COLOR_RGB2BGR))
    disparity = raw.astype(np.float32) / 16.0
    disparity[disparity <= 0] = 0.0
    return disparity
