"""The results of one frame as ROS messages, written once for every ROS library that carries them: the bag writer
(rosbags' types, ros_bag_writer.py) and the live node's publishers (rclpy's, ros2/publishers.py).

What stereo_image_proc and Isaac ROS publish, so RViz and Foxglove show them as they are:
- `stereo_msgs/DisparityImage`: a 32FC1 image, f and T of the rig (0 without one), min/max disparity; a pixel the
  run does not keep (confidence below min_confidence, NaN in the FrameResult) is written below min_disparity;
- `sensor_msgs/Image` 32FC1 confidence in 0..1, and depth, 32FC1 metres (NaN = invalid) or 16UC1 millimetres (0);
- `sensor_msgs/PointCloud2`: x, y, z in metres and PCL's packed rgb, one point per kept pixel with a depth.

A `MessageKit` says how a library builds a message: its classes by ROS name ("sensor_msgs/msg/Image"), how a
uint8[] field takes a numpy buffer, and whether it is ROS 1 (a header's seq; DisparityImage's `T`, ROS 2's `t`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from recsm_export.camera.rig import StereoCalibration
from recsm_export.runtime.depth import depth_from_disparity, depth_png_millimetres, point_cloud

from .ros_images import float_image_fields, millimetre_image_fields

MIN_DISPARITY = 0.0  # the DisparityImage's min_disparity: a pixel the run does not keep is written below it
DEPTH_ENCODINGS = ("32FC1", "16UC1")
_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32
CLOUD_FIELDS = ("x", "y", "z", "rgb")


@dataclass(frozen=True)
class MessageKit:
    types: Callable[[str], type]  # "sensor_msgs/msg/Image" -> the library's class
    blob: Callable[[np.ndarray], object] = lambda array: array  # a flat uint8 array -> what a uint8[] field takes
    ros1: bool = False

    def make(self, type_name: str, /, **fields):
        return self.types(type_name)(**fields)


def header(kit: MessageKit, sec: int, nanosec: int, frame_id: str, seq: int = 0):
    time = kit.make("builtin_interfaces/msg/Time", sec=int(sec), nanosec=int(nanosec))
    if kit.ros1:
        return kit.make("std_msgs/msg/Header", seq=seq, stamp=time, frame_id=frame_id)
    return kit.make("std_msgs/msg/Header", stamp=time, frame_id=frame_id)


def _image(kit: MessageKit, head, fields: dict):
    fields = dict(fields, data=kit.blob(fields["data"]))
    return kit.make("sensor_msgs/msg/Image", header=head, **fields)


def rig_numbers(calibration: StereoCalibration | None) -> tuple[float, float]:
    """(f, T) of a DisparityImage: the rectified focal length in pixels and the baseline in metres; 0, 0 without a rig."""
    return (calibration.fx, calibration.baseline) if calibration is not None else (0.0, 0.0)


def marked_disparity(disparity: np.ndarray) -> np.ndarray:
    """float32 disparity with the pixels not kept (NaN) below min_disparity: stereo_image_proc's invalid."""
    return np.where(np.isnan(disparity), np.float32(MIN_DISPARITY - 1.0), disparity).astype(np.float32)


def disparity_image(kit: MessageKit, head, disparity: np.ndarray, calibration: StereoCalibration | None):
    image = _image(kit, head, float_image_fields(marked_disparity(disparity)))
    height, width = disparity.shape
    window = kit.make("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=height, width=width, do_rectify=False)
    f, baseline = rig_numbers(calibration)
    rig = {"T" if kit.ros1 else "t": float(baseline)}  # ROS 1 spells it T
    return kit.make("stereo_msgs/msg/DisparityImage", header=head, image=image, f=float(f), valid_window=window,
                    min_disparity=MIN_DISPARITY, max_disparity=float(width), delta_d=1.0 / 256, **rig)


def confidence_image(kit: MessageKit, head, confidence: np.ndarray):
    return _image(kit, head, float_image_fields(confidence))


def depth_metres(disparity: np.ndarray, calibration: StereoCalibration) -> np.ndarray:
    """float32 depth in metres, NaN where there is none (a pixel not kept, or a disparity at or below 0)."""
    depth = depth_from_disparity(disparity, calibration.fx, calibration.baseline)
    return np.where(depth > 0, depth, np.float32(np.nan)).astype(np.float32)


def depth_image(kit: MessageKit, head, disparity: np.ndarray, calibration: StereoCalibration, encoding: str = "32FC1"):
    if encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"a depth image is one of {', '.join(DEPTH_ENCODINGS)}, got {encoding!r}")
    depth = depth_metres(disparity, calibration)
    fields = float_image_fields(depth) if encoding == "32FC1" else millimetre_image_fields(depth_png_millimetres(depth))
    return _image(kit, head, fields)


def packed_cloud(disparity: np.ndarray, left: np.ndarray, calibration: StereoCalibration) -> np.ndarray:
    """The kept pixels with a depth as PointCloud2 rows: x, y, z float32 and PCL's packed rgb (read as a float32)."""
    points, colours = point_cloud(disparity, calibration.q, colours=left)
    packed = np.zeros(len(points), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    packed["x"], packed["y"], packed["z"] = points[:, 0], points[:, 1], points[:, 2]
    rgb = colours.astype(np.uint32)
    packed["rgb"] = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    return packed


def point_cloud2(kit: MessageKit, head, disparity: np.ndarray, left: np.ndarray, calibration: StereoCalibration):
    packed = packed_cloud(disparity, left, calibration)
    fields = [kit.make("sensor_msgs/msg/PointField", name=name, offset=4 * i, datatype=_FLOAT32, count=1)
              for i, name in enumerate(CLOUD_FIELDS)]
    return kit.make("sensor_msgs/msg/PointCloud2", header=head, height=1, width=len(packed), fields=fields,
                    is_bigendian=False, point_step=16, row_step=16 * len(packed), data=kit.blob(packed.view(np.uint8).ravel()),
                    is_dense=True)
