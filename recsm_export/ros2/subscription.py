"""A stereo stream from a live ROS 2 graph: one more StereoSource, read from subscriptions instead of a file.

Subscribes `left/image_rect` and `right/image_rect` (`sensor_msgs/Image`, any encoding ros_images.py reads) or, with
image_transport `compressed`, image_transport's `left/image_rect/compressed` (`CompressedImage`), and
`left/camera_info` and `right/camera_info`: relative names, so a namespace or `--ros-args -r` remaps them. The
images are rectified already (image_rect): the camera info gives f, T and Q only, nothing is remapped here.

The subscriptions' callbacks (the executor's thread) pair left and right by stamp (stream/stamp_pairing.py) and keep
the newest pair alone; iterating decodes and yields it (recsm-run's reader thread, which keeps the newest record
for the runner, as for a camera): while a frame is in inference, every pair but the newest is dropped and counted.
Each record carries its left header as its stamp, the rig of the newest camera info on both sides (None
without, said once) and its stream's number: every pair formed, stepped or dropped, is checked for a jump in the
stamps (continuity.py).
"""

from __future__ import annotations

import threading
import time

from recsm_export.camera.rig import CalibrationError
from recsm_export.camera.camera_info import CameraInfo, calibration_from_camera_info
from recsm_export.stream.ros_images import ImageDecodeError, compressed_to_rgb, image_to_rgb
from recsm_export.stream.source import NEWEST_FRAME, FrameRecord, FrameStamp, StereoSource
from recsm_export.stream.stamp_pairing import LEFT, RIGHT, StampPairer

from .continuity import StampContinuity
from .options import NodeOptions

SIDES = ("left", "right")


def image_topic(side: str, transport: str) -> str:
    return f"{side}/image_rect" + ("/compressed" if transport == "compressed" else "")


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class Ros2StereoSource(StereoSource):
    """Subscribed in `__enter__` (`open`); `close` (its `__exit__`) ends the iteration."""

    kind = "ROS 2 topics"
    delivery = NEWEST_FRAME
    stamps = True

    def __init__(self, node, options: NodeOptions, qos, say):
        """node: the rclpy node; qos: the subscriptions' QoSProfile; say(text): the node's log, once per text."""
        super().__init__()
        self.node, self.qos = node, qos
        self.say = say
        self.compressed = options.image_transport == "compressed"
        self.pairer = StampPairer(int(round(options.slop * 1e9)), options.queue_size)
        self.stamps = StampContinuity(options.max_stamp_gap)  # every pair formed: which stream it belongs to
        self.frame_size = None  # known from the first pair
        self.fps = 0.0
        self.received = [0, 0]  # images per side
        self.replaced = 0  # pairs a newer one replaced before the reader took them
        self.undecodable = 0
        self.frames_read = 0
        self._lock = threading.Condition()
        self._newest = None  # (left message, right message, perf_counter when paired, its stream)
        self._closed = False
        self._infos: list[CameraInfo | None] = [None, None]
        self._rig_key, self._rig = None, None
        self.topics = [image_topic(side, options.image_transport) for side in SIDES]
        self.info_topics = [f"{side}/camera_info" for side in SIDES]
        self.subscriptions = []

    def open(self) -> None:
        from sensor_msgs.msg import CameraInfo as CameraInfoMessage, CompressedImage, Image

        node, qos = self.node, self.qos
        message_type = CompressedImage if self.compressed else Image
        self.subscriptions = [
            node.create_subscription(message_type, self.topics[side], lambda m, s=side: self._image(s, m), qos)
            for side in (LEFT, RIGHT)]
        self.subscriptions += [
            node.create_subscription(CameraInfoMessage, self.info_topics[side], lambda m, s=side: self._info(s, m), qos)
            for side in (LEFT, RIGHT)]

    # --- the executor's thread ------------------------------------------------------------
    def _image(self, side: int, message) -> None:
        with self._lock:
            self.received[side] += 1
            for left, right in self.pairer.add(side, stamp_ns(message.header), message):
                if self._newest is not None:
                    self.replaced += 1
                self._newest = (left, right, time.perf_counter(), self.stamps.arrived(stamp_ns(left.header)))
                self._lock.notify()

    def _info(self, side: int, message) -> None:
        info = CameraInfo.from_message(message)
        with self._lock:
            self._infos[side] = info

    def set_live(self, options: NodeOptions) -> None:
        """The live settings a running node changed: the pairing's slop, the stamps' max gap."""
        with self._lock:
            self.pairer.tolerance_ns = int(round(options.slop * 1e9))
            self.stamps.max_gap_s = options.max_stamp_gap

    # --- the reader's thread --------------------------------------------------------------
    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._lock.notify_all()

    def counts(self) -> dict:
        with self._lock:
            return {"received": list(self.received), "unpaired": list(self.pairer.unpaired), "replaced": self.replaced,
                    "duplicates": list(self.pairer.duplicates), "undecodable": self.undecodable}

    def _take(self):
        with self._lock:
            while self._newest is None and not self._closed:
                self._lock.wait(0.2)
            if self._closed:
                return None
            pair, self._newest = self._newest, None
            return pair, tuple(self._infos)

    def _rgb(self, message):
        if self.compressed:
            return compressed_to_rgb(message.data)
        return image_to_rgb(int(message.height), int(message.width), str(message.encoding), int(message.step), message.data,
                            bool(message.is_bigendian))

    def rig(self, infos, size):
        """The rig of the two camera infos for frames of `size` (h, w), or None (said once per reason)."""
        key = (infos, size)
        if key == self._rig_key:
            return self._rig
        self._rig_key, self._rig = key, None
        missing = [self.info_topics[side] for side in (LEFT, RIGHT) if infos[side] is None]
        if missing:
            self.say(f"no camera info on {', '.join(missing)}: publishing disparity only (DisparityImage f = T = 0, no depth, "
                     "no points2)")
        elif any(not info.k or info.k[0] == 0 for info in infos):
            self.say("the camera info is all zeros (an uncalibrated camera): publishing disparity only")
        else:
            try:
                rig = calibration_from_camera_info(infos[LEFT], infos[RIGHT], " and ".join(self.info_topics))
                rig.check_frame_size(size[1], size[0])
                self._rig = rig
            except CalibrationError as error:
                self.say(f"{error}: publishing disparity only")
        return self._rig

    def __iter__(self):
        index = 0
        while True:
            taken = self._take()
            if taken is None:
                return
            (left_message, right_message, paired, stream), infos = taken
            try:
                left, right = self._rgb(left_message), self._rgb(right_message)
            except ImageDecodeError as error:
                self.undecodable += 1
                self.say(f"an image that cannot be read ({error}): its pair dropped")
                continue
            if left.shape != right.shape:
                self.undecodable += 1
                self.say(f"left is {left.shape[1]}x{left.shape[0]}, right {right.shape[1]}x{right.shape[0]}: pairs of unequal "
                         "sizes dropped")
                continue
            self.frame_size = left.shape[:2]
            header = left_message.header
            stamp = FrameStamp(int(header.stamp.sec), int(header.stamp.nanosec), str(header.frame_id), stamp_ns(header))
            self.frames_read = index + 1
            yield FrameRecord(index, left, right, captured=paired, stamp=stamp, calibration=self.rig(infos, left.shape[:2]),
                              stream=stream)
            index += 1
