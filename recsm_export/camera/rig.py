"""A calibrated stereo rig: both cameras' intrinsics and distortion, their pose, and the rectification that makes
their rows meet (`StereoCalibration`), with the errors of one that cannot be made or read (`CalibrationError`).
Found from chessboard pairs by chessboard.py, stored and read back by calibration_files.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recsm_export.errors import RunError


class CalibrationError(RunError, ValueError):
    """A calibration that cannot be made or read; the message names the file and the problem."""


@dataclass
class StereoCalibration:
    image_size: tuple[int, int] | None  # (width, height) of the raw frames; None: any (minimal, rectified)
    k1: np.ndarray | None = None  # 3x3 intrinsics of the left camera
    d1: np.ndarray | None = None  # distortion coefficients
    k2: np.ndarray | None = None
    d2: np.ndarray | None = None
    r: np.ndarray | None = None  # rotation of the right camera relative to the left
    t: np.ndarray | None = None  # translation (metres)
    r1: np.ndarray | None = None  # rectifying rotations
    r2: np.ndarray | None = None
    p1: np.ndarray | None = None  # 3x4 projections in the rectified frame
    p2: np.ndarray | None = None
    q: np.ndarray | None = None  # 4x4 disparity-to-depth reprojection
    rms: float | None = None  # stereo RMS reprojection error (px)
    source: str = ""
    rectified: bool = False  # frames are already rectified: nothing to remap
    rectified_size: tuple[int, int] | None = None  # (width, height) after rectification; None: image_size

    @property
    def output_size(self) -> tuple[int, int] | None:
        return self.rectified_size or self.image_size

    def check_frame_size(self, width: int, height: int) -> None:
        """A frame size other than the calibrated one means the file belongs to another camera or mode."""
        if self.image_size is not None and tuple(self.image_size) != (width, height):
            raise CalibrationError(f"{self.source}: the calibration is for {self.image_size[0]}x{self.image_size[1]} frames, "
                                   f"these are {width}x{height}")

    @property
    def fx(self) -> float:
        return float(self.p1[0, 0])

    @property
    def baseline(self) -> float:
        """Metres between the rectified camera centres: P2[0, 3] = -fx * baseline."""
        return float(-self.p2[0, 3] / self.p2[0, 0])
