"""recsm-run --out-bag: the results as ROS messages in a new bag, each stamped with its source pair's header
(the messages' content is ros_messages.py's, as the live node publishes them).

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
import dataclasses
import shutil
from dataclasses import dataclass
from pathlib import Path

from recsm_export.camera.rig import StereoCalibration
from recsm_export.files.process_lock import ProcessLock
from recsm_export.files.staging import process_alive
from recsm_export.runtime.runner_options import OptionError, option

from . import ros_messages
from .ros_bag import BagFormat
from .ros_messages import DEPTH_ENCODINGS
from .sinks import Sink
from .source import FrameStamp

FORMATS = {"ros1": BagFormat(1, "bag"), "ros2": BagFormat(2, "sqlite3"), "mcap": BagFormat(2, "mcap")}
TOPICS = {"disparity": "/recsm/disparity", "depth": "/recsm/depth", "points": "/recsm/points", "confidence": "/recsm/confidence"}


@dataclass(frozen=True)
class BagOutput:
    """recsm-run's --out-bag: given (a path), the results are written to that new bag as well."""

    path: Path = option(None, "with --bag: also write the results as ROS messages to this new bag (DisparityImage, depth "
                        "Image, PointCloud2; stamped like the source)", "--out-bag", enables=True)
    format_name: str | None = option(None, "ros1 (.bag), ros2 (sqlite3) or mcap (ROS 2) (default: the input bag's)",
                                     "--out-bag-format")
    # One of DEPTH_ENCODINGS; None: 32FC1 where the run has a rig, else no depth topic (for_run decides).
    depth_encoding: str | None = option(None, "with --out-bag: a depth Image topic, 32FC1 metres or 16UC1 millimetres "
                                        "(needs the rig; default: 32FC1 when the rig is known)", "--bag-depth")
    cloud_every: int = option(0, "with --out-bag: a PointCloud2 every N frames (needs the rig; 0: none)", "--cloud-every",
                              min=0)
    format: BagFormat | None = option(None, "the format written (for_run: format_name's, or the input bag's)", cli=False)

    def __post_init__(self) -> None:
        if self.format_name is not None and self.format_name not in FORMATS:
            raise OptionError("format_name", f"must be one of {', '.join(FORMATS)}, got {self.format_name!r}")
        if self.depth_encoding is not None and self.depth_encoding not in DEPTH_ENCODINGS:
            raise OptionError("depth_encoding", f"must be one of {', '.join(DEPTH_ENCODINGS)}, got {self.depth_encoding!r}")
        if self.format is None and self.format_name is not None:
            object.__setattr__(self, "format", FORMATS[self.format_name])

    def for_run(self, recorded_as: BagFormat | None, calibration: StereoCalibration | None) -> "BagOutput":
        """The output once the run's source (the bag it was recorded as) and rig (its CameraInfo, or --calib) are known."""
        return dataclasses.replace(self, format=self.format or recorded_as,
                                   depth_encoding=self.depth_encoding or ("32FC1" if calibration is not None else None))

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
        self.kit = ros_messages.MessageKit(self.types.__getitem__, ros1=self.ros1)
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

    def _put(self, topic: str, message, stamp: FrameStamp) -> None:
        msgtype = message.__msgtype__
        data = self.store.serialize_ros1(message, msgtype) if self.ros1 else self.store.serialize_cdr(message, msgtype)
        self.writer.write(self.connections[topic], stamp.bag_time, data)

    def write(self, frame):
        index, disparity, stamp, kit = frame.index, frame.disparity, frame.stamp, self.kit
        if self.writer is None:
            self._open_writer(frame.confidence is not None)
        head = ros_messages.header(kit, stamp.sec, stamp.nanosec, stamp.frame_id, seq=index)
        self._put("disparity", ros_messages.disparity_image(kit, head, disparity, self.calibration), stamp)
        if frame.confidence is not None:
            self._put("confidence", ros_messages.confidence_image(kit, head, frame.confidence), stamp)
        if self.output.depth_encoding:
            self._put("depth", ros_messages.depth_image(kit, head, disparity, self.calibration, self.output.depth_encoding), stamp)
        if self.output.cloud_every and index % self.output.cloud_every == 0:
            self._put("points", ros_messages.point_cloud2(kit, head, disparity, frame.left, self.calibration), stamp)

    def close(self) -> None:
        if self.writer is None:  # no frame: still a whole, empty bag
            self._open_writer(False)
        self.writer.close()
        if Path(self.output.path).exists():  # another run finished the same path first: its bag is not ours to replace
            raise FileExistsError(f"--out-bag {self.output.path} was written by another run while this one ran; this run's "
                                  f"bag is kept at {self.temporary}")
        os.replace(self.temporary, self.output.path)
