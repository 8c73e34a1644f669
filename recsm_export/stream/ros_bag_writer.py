"""recsm-run --out-bag: the results as ROS messages in a new bag, each stamped with its source pair's header.

Topics (what stereo_image_proc and Isaac ROS publish, so RViz and Foxglove show them as they are):
- `/recsm/disparity`: `stereo_msgs/DisparityImage` (32FC1 image, f and T of the rig, min/max disparity);
- `/recsm/depth`: `sensor_msgs/Image`, 32FC1 metres (NaN = invalid) or 16UC1 millimetres (0 = invalid);
- `/recsm/points`: `sensor_msgs/PointCloud2` every N frames: x, y, z in metres and packed rgb, valid pixels only;
- `/recsm/confidence`: `sensor_msgs/Image` 32FC1 in 0..1, where the bundle has a confidence (same header as the disparity).
Pixels below --min-confidence are below the DisparityImage's min_disparity, NaN depth (0 in 16UC1) and no point.

The bag is written under a temporary name beside its path and renamed into place when the run closes it, so
the path holds a whole bag or nothing, also after SIGINT (with the frames done by then)."""

from __future__ import annotations

import glob
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recsm_export.camera.calibration import StereoCalibration
from recsm_export.files.process_lock import ProcessLock
from recsm_export.files.staging import process_alive
from recsm_export.runtime.depth import (
    depth_from_disparity,
    depth_png_millimetres,
    point_cloud,
)

from .ros_bag import BagFormat
from .source import FrameStamp
from .ros_images import float_image_fields, millimetre_image_fields
from .sinks import Sink

FORMATS = {"ros1": BagFormat(1, "bag"), "ros2": BagFormat(2, "sqlite3"), "mcap": BagFormat(2, "mcap")}
DEPTH_ENCODINGS = ("32FC1", "16UC1")
TOPICS = {"disparity": "/recsm/disparity", "depth": "/recsm/depth", "points": "/recsm/points", "confidence": "/recsm/confidence"}
MIN_DISPARITY = 0.0  # the DisparityImage's min_disparity: a pixel the run does not keep is written below it
_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


@dataclass(frozen=True)
class BagOutput:
    path: Path
    format: BagFormat
    depth_encoding: str | None = None  # one of DEPTH_ENCODINGS; None: no depth topic
    cloud_every: int = 0  # a PointCloud2 every N frames; 0: none

    def lock(self) -> ProcessLock:
        """Held by the run writing this bag from before its first frame to the rename: a second run onto the same path
        is refused while the first lives (it would finish first and leave the first run's frames without a bag)."""
        path = Path(self.path)
        return ProcessLock(path.with_name(f".{path.name}.lock"), f"another recsm-run writing --out-bag {path}")

    def check(self, calibration: StereoCalibration | None) -> None:
        """ValueError naming the problem, before anything is computed."""
        path = Path(self.path)
        if path.exists() or path.is_symlink():
            raise ValueError(f"--out-bag {path} exists: recsm-run writes a new bag, never over a file (remove it or choose another)")
        if not path.parent.is_dir():
            raise ValueError(f"--out-bag {path}: its folder {path.parent} does not exist")
        if not os.access(path.parent, os.W_OK):
            raise ValueError(f"--out-bag {path}: its folder {path.parent} is not writable")
        if self.format.ros == 1 and path.suffix != ".bag":
            raise ValueError(f"--out-bag {path}: a ROS 1 bag is a .bag file (or choose --out-bag-format ros2 / mcap)")
        if self.depth_encoding not in (None, *DEPTH_ENCODINGS):
            raise ValueError(f"--bag-depth must be one of {', '.join(DEPTH_ENCODINGS)}, got {self.depth_encoding!r}")
        if (self.depth_encoding or self.cloud_every) and calibration is None:
            raise ValueError("depth and point clouds in --out-bag need the rig: the bag has no CameraInfo beside its image "
                             "topics, so give --calib FILE")


class BagSink(Sink):
    """Writes each frame's messages into the output bag, dated by the frame's own stamp (its source pair's header)."""

    def __init__(self, output: BagOutput, calibration: StereoCalibration | None):
        from rosbags.typesys import Stores, get_typestore

        self.output, self.calibration = output, calibration
        self.ros1 = output.format.ros == 1
        self.store = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        self.types = self.store.types
        path = Path(output.path)
        # This run's own temporary bag: another run writing the same path has its own, and only the leftovers of a
        # run that is no longer alive (killed before it renamed its bag into place) are removed.
        self.temporary = path.with_name(f".{path.name}.{os.getpid()}.partial")
        for leftover in path.parent.glob(f".{glob.escape(path.name)}.*.partial"):
            owner = leftover.name[len(path.name) + 2: -len(".partial")]
            if owner.isdigit() and (int(owner) == os.getpid() or not process_alive(int(owner))):
                shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink(missing_ok=True)
        self.writer = None  # opened by the thread that writes: SQLite storage stays in the thread that made it
        self.connections = {}

    def _open_writer(self, confidence: bool) -> None:
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.writer = Writer(self.temporary)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if self.output.format.storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer(self.temporary, version=9, storage_plugin=plugin)
        self.writer.open()
        topics = {"disparity": "stereo_msgs/msg/DisparityImage"}
        if confidence:
            topics["confidence"] = "sensor_msgs/msg/Image"
        if self.output.depth_encoding:
            topics["depth"] = "sensor_msgs/msg/Image"
        if self.output.cloud_every:
            topics["points"] = "sensor_msgs/msg/PointCloud2"
        for name, msgtype in topics.items():
            self.connections[name] = self.writer.add_connection(TOPICS[name], msgtype, typestore=self.store)

    def _header(self, index: int, stamp: FrameStamp):
        time = self.types["builtin_interfaces/msg/Time"](sec=stamp.sec, nanosec=stamp.nanosec)
        if self.ros1:
            return self.types["std_msgs/msg/Header"](seq=index, stamp=time, frame_id=stamp.frame_id)
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=stamp.frame_id)

    def _put(self, topic: str, message, stamp: FrameStamp) -> None:
        msgtype = message.__msgtype__
        data = self.store.serialize_ros1(message, msgtype) if self.ros1 else self.store.serialize_cdr(message, msgtype)
        self.writer.write(self.connections[topic], stamp.bag_time, data)

    def write(self, frame):
        index, left, disparity = frame.index, frame.left, frame.disparity
        if self.writer is None:
            self._open_writer(frame.confidence is not None)
        stamp = frame.stamp
        header = self._header(index, stamp)
        # stereo_image_proc's convention: a pixel below min_disparity is invalid.
        marked = np.where(np.isnan(disparity), np.float32(MIN_DISPARITY - 1.0), disparity).astype(np.float32)
        image = self.types["sensor_msgs/msg/Image"](header=header, **float_image_fields(marked))
        height, width = disparity.shape
        window = self.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=height, width=width,
                                                                do_rectify=False)
        f, baseline = (self.calibration.fx, self.calibration.baseline) if self.calibration is not None else (0.0, 0.0)
        rig = {"T" if self.ros1 else "t": float(baseline)}  # ROS 1 spells it T
        self._put("disparity", self.types["stereo_msgs/msg/DisparityImage"](
            header=header, image=image, f=float(f), valid_window=window, min_disparity=MIN_DISPARITY, max_disparity=float(width),
            delta_d=1.0 / 256, **rig), stamp)
        if frame.confidence is not None:
            self._put("confidence", self.types["sensor_msgs/msg/Image"](header=header, **float_image_fields(frame.confidence)), stamp)
        if self.output.depth_encoding:
            depth = depth_from_disparity(disparity, f, baseline)
            fields = (float_image_fields(np.where(depth > 0, depth, np.nan)) if self.output.depth_encoding == "32FC1"
                      else millimetre_image_fields(depth_png_millimetres(depth)))
            self._put("depth", self.types["sensor_msgs/msg/Image"](header=header, **fields), stamp)
        if self.output.cloud_every and index % self.output.cloud_every == 0:
            self._put("points", self._cloud(header, disparity, left), stamp)

    def _cloud(self, header, disparity, left):
        points, colours = point_cloud(disparity, self.calibration.q, colours=left)
        packed = np.zeros(len(points), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
        packed["x"], packed["y"], packed["z"] = points[:, 0], points[:, 1], points[:, 2]
        rgb = colours.astype(np.uint32)
        packed["rgb"] = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]  # PCL's packed rgb, read as a float32 field
        point_field = self.types["sensor_msgs/msg/PointField"]
        fields = [point_field(name=name, offset=4 * i, datatype=_FLOAT32, count=1) for i, name in enumerate(("x", "y", "z", "rgb"))]
        return self.types["sensor_msgs/msg/PointCloud2"](
            header=header, height=1, width=len(points), fields=fields, is_bigendian=False, point_step=16,
            row_step=16 * len(points), data=packed.view(np.uint8).ravel(), is_dense=True)

    def close(self) -> None:
        if self.writer is None:  # no frame: still a whole, empty bag
            self._open_writer(False)
        self.writer.close()
        if Path(self.output.path).exists():  # another run finished the same path first: its bag is not ours to replace
            raise FileExistsError(f"--out-bag {self.output.path} was written by another run while this one ran; this run's "
                                  f"bag is kept at {self.temporary}")
        os.replace(self.temporary, self.output.path)
