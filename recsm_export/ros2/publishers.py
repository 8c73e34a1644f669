"""The node's outputs: one more Sink, publishing each frame's results with its left image's header.

- `disparity`: `stereo_msgs/DisparityImage`, f and T from the camera info (0 without), pixels below min_confidence
  below min_disparity;
- `confidence`: `sensor_msgs/Image` 32FC1 in 0..1 (a bundle with a confidence output);
- `depth`: `sensor_msgs/Image` 32FC1 metres, NaN where there is none (with the camera info);
- `points2`: `sensor_msgs/PointCloud2`, x, y, z + packed rgb in the left camera's frame, one point per kept pixel
  with a depth (with the camera info; the `points` parameter turns it off).

The messages' content is stream/ros_messages.py's, as recsm-run --out-bag writes it; here it is built from rclpy's
classes. A frame's messages are published one after another on the node's loop, so a stop lands between frames.
"""

from __future__ import annotations

import array
import importlib

import numpy as np

from recsm_export.stream import ros_messages
from recsm_export.stream.sinks import FrameResult, Sink

TOPICS = {"disparity": "disparity", "confidence": "confidence", "depth": "depth", "points": "points2"}


def rclpy_type(name: str):
    """'sensor_msgs/msg/Image' -> sensor_msgs.msg.Image."""
    package, kind, message = name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), message)


def _blob(values: np.ndarray) -> array.array:
    return array.array("B", np.ascontiguousarray(values).tobytes())  # rclpy's uint8[] (a copy at memcpy speed)


KIT = ros_messages.MessageKit(rclpy_type, blob=_blob)


class Ros2Publishers(Sink):
    def __init__(self, node, qos, confidence: bool, points: bool):
        from sensor_msgs.msg import Image, PointCloud2
        from stereo_msgs.msg import DisparityImage

        self.publishers = {"disparity": node.create_publisher(DisparityImage, TOPICS["disparity"], qos),
                           "depth": node.create_publisher(Image, TOPICS["depth"], qos)}
        if confidence:
            self.publishers["confidence"] = node.create_publisher(Image, TOPICS["confidence"], qos)
        if points:
            self.publishers["points"] = node.create_publisher(PointCloud2, TOPICS["points"], qos)
        self.published = 0

    def messages(self, frame: FrameResult) -> dict:
        """The frame's messages by output (what write publishes)."""
        stamp, rig = frame.stamp, frame.calibration
        head = ros_messages.header(KIT, stamp.sec, stamp.nanosec, stamp.frame_id)
        out = {"disparity": ros_messages.disparity_image(KIT, head, frame.disparity, rig)}
        if frame.confidence is not None and "confidence" in self.publishers:
            out["confidence"] = ros_messages.confidence_image(KIT, head, frame.confidence)
        if rig is not None:
            out["depth"] = ros_messages.depth_image(KIT, head, frame.disparity, rig)
            if "points" in self.publishers:
                out["points"] = ros_messages.point_cloud2(KIT, head, frame.disparity, frame.left, rig)
        return out

    def write(self, frame: FrameResult) -> None:
        for name, message in self.messages(frame).items():
            self.publishers[name].publish(message)
        self.published += 1
