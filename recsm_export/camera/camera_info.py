"""A stereo rig from ROS's two `sensor_msgs/CameraInfo` messages (left and right).

ROS stores what OpenCV's stereoRectify gives, per camera: K (raw intrinsics), D (distortion), R (the
rectifying rotation) and P (the 3x4 projection in the rectified frame, the right one's P[0,3] = -fx' * B).
That is exactly the raw-frame calibration recsm-run rectifies with, so nothing is recomputed. A pair whose
D is zero, R the identity and K equal to P's left 3x3 describes images that are already rectified.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recsm_export.runtime.depth import reprojection_matrix

from .rig import CalibrationError, StereoCalibration

DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "")  # OpenCV's 5- and 8-coefficient models


@dataclass(frozen=True)
class CameraInfo:
    """The fields of one CameraInfo message that a rig needs (ROS 1 spells them D, K, R, P)."""

    width: int
    height: int
    distortion_model: str
    d: tuple[float, ...]
    k: tuple[float, ...]
    r: tuple[float, ...]
    p: tuple[float, ...]

    @classmethod
    def from_message(cls, message) -> "CameraInfo":
        def field(lower: str):
            return tuple(float(v) for v in getattr(message, lower, getattr(message, lower.upper(), ())))

        return cls(int(message.width), int(message.height), str(message.distortion_model), field("d"), field("k"),
                   field("r"), field("p"))


def calibration_from_camera_info(left: CameraInfo, right: CameraInfo, source: str) -> StereoCalibration:
    """The rig the two messages describe; CalibrationError (naming `source`) for one that cannot be used."""
    for side, info in (("left", left), ("right", right)):
        if len(info.k) != 9 or len(info.r) != 9 or len(info.p) != 12:
            raise CalibrationError(f"{source}: the {side} CameraInfo has K/R/P of {len(info.k)}/{len(info.r)}/{len(info.p)} "
                                   "numbers, expected 9/9/12 (an uncalibrated camera?)")
        if info.distortion_model not in DISTORTION_MODELS:
            raise CalibrationError(f"{source}: the {side} CameraInfo's distortion model {info.distortion_model!r} is not "
                                   f"one OpenCV's pinhole model takes ({', '.join(m for m in DISTORTION_MODELS if m)})")
        if not np.isfinite(np.array(info.k + info.r + info.p + info.d)).all():
            raise CalibrationError(f"{source}: the {side} CameraInfo holds a non-finite number")
    if (left.width, left.height) != (right.width, right.height):
        raise CalibrationError(f"{source}: the left CameraInfo is {left.width}x{left.height}, the right "
                               f"{right.width}x{right.height}: a stereo pair has one size")
    k1, k2 = (np.array(i.k).reshape(3, 3) for i in (left, right))
    r1, r2 = (np.array(i.r).reshape(3, 3) for i in (left, right))
    p1, p2 = (np.array(i.p).reshape(3, 4) for i in (left, right))
    fx = p1[0, 0]
    if not fx > 0 or not p2[0, 0] > 0:
        raise CalibrationError(f"{source}: the rectified focal lengths P[0,0] must be positive, got {fx} and {p2[0, 0]}")
    baseline = -p2[0, 3] / p2[0, 0]
    if not baseline > 0:
        raise CalibrationError(f"{source}: the right CameraInfo's P[0,3] must be -fx * baseline < 0 (the right camera to "
                               f"the right of the left one), got {p2[0, 3]}")
    d1, d2 = (np.array(i.d, np.float64) for i in (left, right))
    size = (left.width, left.height)
    q = reprojection_matrix(fx, p1[0, 2], p1[1, 2], baseline)
    rectified = all(not d.any() and np.allclose(r, np.eye(3)) and np.allclose(k, p[:, :3])
                    for d, r, k, p in ((d1, r1, k1, p1), (d2, r2, k2, p2)))
    if rectified:
        return StereoCalibration(size, p1=p1, p2=p2, q=q, source=source, rectified=True)
    return StereoCalibration(size, k1=k1, d1=d1 if d1.size else np.zeros(5), k2=k2, d2=d2 if d2.size else np.zeros(5),
                             r1=r1, r2=r2, p1=p1, p2=p2, q=q, source=source)

