"""Raw frames of a calibrated rig -> rectified frames, with maps computed once (OpenCV).

cv2.initUndistortRectifyMap gives, for every rectified pixel, where it lies in the raw image;
cv2.remap then samples there. Done once per run, the per-frame cost is two remaps.
"""

from __future__ import annotations

import cv2
import numpy as np

from .rig import CalibrationError, StereoCalibration


class Rectifier:
    def __init__(self, calibration: StereoCalibration):
        self.calibration = calibration
        self._maps = None
        if calibration.rectified:
            return
        c = calibration
        missing = [name for name in ("k1", "d1", "k2", "d2", "r1", "r2", "p1", "p2") if getattr(c, name) is None]
        if missing or c.image_size is None:
            raise CalibrationError(f"{c.source}: cannot rectify raw frames without {', '.join(missing or ['the image size'])}")
        size = c.output_size
        self._maps = [cv2.initUndistortRectifyMap(k, d, r, p[:, :3], size, cv2.CV_32FC2)[0]
                      for k, d, r, p in ((c.k1, c.d1, c.r1, c.p1), (c.k2, c.d2, c.r2, c.p2))]

    def __call__(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calibration.check_frame_size(left.shape[1], left.shape[0])
        if self._maps is None:
            return left, right
        return tuple(cv2.remap(image, mapping, None, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT)
                     for image, mapping in zip((left, right), self._maps))
