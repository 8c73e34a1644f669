"""A stereo stream from a ROS bag, read with rosbags (no ROS installation): ROS 1 `.bag` files and ROS 2 bags
(a folder with metadata.yaml, holding .db3 or .mcap storage).

The left and right images (`sensor_msgs/Image` or `CompressedImage`) are paired by header stamp within a
tolerance; a frame without a partner is skipped and counted as a problem of the run, and so is an image recorded
twice (the same stamp again on its topic), which is stepped once. `CameraInfo` beside each image topic gives the
rig: in the topic's namespace (`/stereo/left/image_raw` -> `/stereo/left/camera_info`), for a compressed topic in
its base topic's, as image_transport lays them out (`/stereo/left/image_raw/compressed` -> the same). An all-zero
CameraInfo is what a driver publishes for an uncalibrated camera: no rig, said once (--calib gives one).
"""

from __future__ import annotations

from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

from recsm_export.extras import MissingExtraError, require_extra
from recsm_export.camera.rig import CalibrationError, StereoCalibration
from recsm_export.camera.camera_info import CameraInfo, calibration_from_camera_info

from .ros_images import ImageDecodeError, compressed_to_rgb, image_to_rgb
from .source import FrameRecord, FrameStamp, StereoSource, StreamError
from .stamp_pairing import StampPairer

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"


@dataclass(frozen=True)
class BagTopic:
    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagFormat:
    ros: int  # 1 or 2
    storage: str  # "bag" (ROS 1), "sqlite3" or "mcap" (ROS 2)


def bag_path(path: Path) -> Path:
    """The path rosbags opens: a ROS 1 file, or a ROS 2 bag's folder (also when given a file inside it)."""
    path = Path(path)
    if not path.exists():
        raise StreamError(f"{path}: no such bag")
    if path.is_file() and path.suffix != ".bag":
        if (path.parent / "metadata.yaml").is_file():
            return path.parent
        raise StreamError(f"{path}: not a ROS 1 .bag, and no metadata.yaml beside it (a ROS 2 bag is its folder)")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise StreamError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    return path


def open_bag(path: Path):
    """An open rosbags AnyReader (close it); StreamError if it is not a bag or rosbags is not installed."""
    try:
        require_extra("ros", "reading ROS bags")
    except MissingExtraError as error:
        raise StreamError(str(error)) from error
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = bag_path(path)
    reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    try:
        reader.open()
    except Exception as error:  # rosbags' reader errors have no common base beyond Exception
        raise StreamError(f"{path}: not a readable ROS bag ({type(error).__name__}: {error})") from error
    return reader


def bag_format(path: Path) -> BagFormat:
    path = bag_path(path)
    if path.is_file():
        return BagFormat(1, "bag")
    return BagFormat(2, "mcap" if any(path.glob("*.mcap")) else "sqlite3")


def bag_topics(path: Path) -> list[BagTopic]:
    """Every topic of the bag with its type and message count, by name."""
    reader = open_bag(path)
    try:
        return sorted((BagTopic(name, info.msgtype or "", info.msgcount) for name, info in reader.topics.items()),
                      key=lambda t: t.name)
    finally:
        reader.close()


def stereo_topics(topics: list[BagTopic]) -> list[tuple[str, str]]:
    """(left, right) image topics that differ only by 'left' -> 'right' in their names."""
    images = {t.name for t in topics if t.msgtype in (IMAGE, COMPRESSED)}
    return [(name, name.replace("left", "right")) for name in sorted(images)
            if "left" in name and name.replace("left", "right") in images]


def _namespace(topic: str) -> str:
    return topic.rstrip("/").rsplit("/", 1)[0]


def _camera_namespace(topic: str, msgtype: str) -> str:
    """Where the CameraInfo of an image topic lies: its namespace, or for image_transport's compressed transport
    (BASE/compressed) the base topic's."""
    base = topic.rstrip("/")
    if msgtype == COMPRESSED and base.rsplit("/", 1)[-1] in ("compressed", "compressedDepth", "theora"):
        base = base.rsplit("/", 1)[0]
    return _namespace(base)


def _stamp_ns(message) -> int:
    return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)


def _rgb(message, msgtype: str):
    if msgtype == COMPRESSED:
        return compressed_to_rgb(message.data)
    return image_to_rgb(int(message.height), int(message.width), str(message.encoding), int(message.step), message.data,
                        bool(message.is_bigendian))


class RosBag(StereoSource):
    """Stereo pairs from a bag in stamp order, each record stamped with its left image's header."""

    stamps = True

    def __init__(self, path: Path, left_topic: str | None = None, right_topic: str | None = None,
                 tolerance_ms: float = 10.0):
        super().__init__()
        self.path, self.format = bag_path(path), bag_format(path)
        self.recorded_as = self.format
        self.inputs = (self.path,)
        self.kind = "ROS 1 bag" if self.format.ros == 1 else f"ROS 2 bag ({self.format.storage})"
        self.tolerance_ns = int(tolerance_ms * 1e6)
        self.left_topic, self.right_topic = left_topic, right_topic

    def open(self) -> None:
        """The stereo topics chosen, the rig read from their CameraInfo, the first pair decoded (the bag is opened for
        each reading and closed after it: nothing stays open between them)."""
        topics = bag_topics(self.path)
        self.left_topic, self.right_topic = self._choose_topics(topics, self.left_topic, self.right_topic)
        by_name = {t.name: t for t in topics}
        self.msgtypes = (by_name[self.left_topic].msgtype, by_name[self.right_topic].msgtype)
        self.calibration = self._camera_info(topics)
        pairs = self._pairs()
        first = next(pairs, None)
        pairs.close()  # closes the bag it opened
        if first is None:
            raise StreamError(f"{self.path}: no left/right pair of {self.left_topic} and {self.right_topic} within "
                              f"{self.tolerance_ns / 1e6:g} ms of each other")
        left, right = self._decode(first)
        if left.shape != right.shape:
            raise StreamError(f"{self.path}: left ({self.left_topic}) is {left.shape[1]}x{left.shape[0]}, right "
                              f"({self.right_topic}) is {right.shape[1]}x{right.shape[0]}: sizes must match")
        self.frame_size = left.shape[:2]
        count, duration = by_name[self.left_topic].count, self._duration_s()
        self.fps = (count - 1) / duration if count > 1 and duration > 0 else 10.0

    def _choose_topics(self, topics: list[BagTopic], left: str | None, right: str | None) -> tuple[str, str]:
        images = {t.name: t for t in topics if t.msgtype in (IMAGE, COMPRESSED)}
        names = ", ".join(sorted(images)) or "none"
        for given, side in ((left, "--left-topic"), (right, "--right-topic")):
            if given is not None and given not in images:
                kind = next((t.msgtype for t in topics if t.name == given), None)
                why = f"is a {kind}, not an image" if kind else "is not in the bag"
                raise StreamError(f"{self.path}: {side} {given} {why} (image topics: {names})")
        if left is not None and right is not None:
            return left, right
        pairs = stereo_topics(topics)
        if left is not None or right is not None:
            pairs = [p for p in pairs if left in (None, p[0]) and right in (None, p[1])]
        if len(pairs) != 1:
            found = "none" if not pairs else " and ".join(f"{l} / {r}" for l, r in pairs)
            raise StreamError(f"{self.path}: name the stereo pair with --left-topic and --right-topic (left/right pairs found: "
                              f"{found}; image topics: {names}; --list-topics shows them all)")
        return pairs[0]

    def _camera_info(self, topics: list[BagTopic]) -> StereoCalibration | None:
        """The rig from the first CameraInfo in each image topic's namespace; None when either is missing."""
        infos = {}
        for side, topic, msgtype in (("left", self.left_topic, self.msgtypes[0]), ("right", self.right_topic, self.msgtypes[1])):
            namespace = _camera_namespace(topic, msgtype)
            candidates = [t.name for t in topics if t.msgtype == CAMERA_INFO and _namespace(t.name) == namespace]
            if len(candidates) != 1:
                self.notes.append(f"{topic} has {'no' if not candidates else 'more than one'} CameraInfo in {namespace or '/'}: "
                                  "no rig from the bag (no depth, DisparityImage f = T = 0); --calib FILE gives one")
                return None
            infos[side] = candidates[0]
        messages = {}
        with closing(open_bag(self.path)) as reader:
            wanted = [c for c in reader.connections if c.topic in infos.values()]
            for connection, _, raw in reader.messages(connections=wanted):
                if connection.topic not in messages:
                    messages[connection.topic] = CameraInfo.from_message(reader.deserialize(raw, connection.msgtype))
                if len(messages) == 2:
                    break
        if len(messages) != 2:
            self.notes.append(f"{', '.join(infos.values())}: no CameraInfo message; no rig from the bag")
            return None
        source = f"{self.path} ({infos['left']}, {infos['right']})"
        uncalibrated = [topic for topic in infos.values() if not messages[topic].k or messages[topic].k[0] == 0]
        if uncalibrated:  # K[0] == 0: the driver's "not calibrated", not a broken rig
            self.notes.append(f"{', '.join(uncalibrated)}: an uncalibrated camera (all-zero CameraInfo): no rig from the bag "
                              "(no depth, DisparityImage f = T = 0); --calib FILE gives one")
            return None
        try:
            return calibration_from_camera_info(messages[infos["left"]], messages[infos["right"]], source)
        except CalibrationError as error:
            raise StreamError(str(error)) from error

    def _duration_s(self) -> float:
        with closing(open_bag(self.path)) as reader:
            return reader.duration / 1e9

    def _pairs(self):
        """(left message, right message, bag time) of each pair, in order; unpaired frames counted."""
        with closing(open_bag(self.path)) as reader:
            wanted = [c for c in reader.connections if c.topic in (self.left_topic, self.right_topic)]
            pairer = StampPairer(self.tolerance_ns)
            self.unpaired, self.duplicates = pairer.unpaired, pairer.duplicates
            for connection, bag_time, raw in reader.messages(connections=wanted):
                side = 0 if connection.topic == self.left_topic else 1
                message = reader.deserialize(raw, connection.msgtype)
                for (left, left_time), (right, _) in pairer.add(side, _stamp_ns(message), (message, bag_time)):
                    yield left, right, left_time
            pairer.finish()

    def _decode(self, pair):
        try:
            return _rgb(pair[0], self.msgtypes[0]), _rgb(pair[1], self.msgtypes[1])
        except ImageDecodeError as error:
            raise StreamError(f"{self.path}: {error}") from error

    def __iter__(self):
        for index, pair in enumerate(self._pairs()):
            try:
                left, right = self._decode(pair)
            except StreamError as error:
                self.problems.truncated_at, self.problems.truncated_detail = index, f"frame {index}: {error}"
                return
            if left.shape != right.shape or left.shape[:2] != self.frame_size:
                self.problems.truncated_at = index
                self.problems.truncated_detail = f"frame {index} of {self.path.name} has a different size from frame 0"
                return
            header = pair[0].header
            stamp = FrameStamp(int(header.stamp.sec), int(header.stamp.nanosec), str(header.frame_id), pair[2])
            yield FrameRecord(index, left, right, stamp=stamp)
        if any(self.duplicates):
            self.problems.others.append(
                f"{self.duplicates[0]} left and {self.duplicates[1]} right image(s) repeated the stamp of the one before on "
                "their topic (recorded twice): dropped, each stamp stepped once")
        if any(self.unpaired):
            self.problems.others.append(
                f"{self.unpaired[0]} left and {self.unpaired[1]} right image(s) had no partner within "
                f"{self.tolerance_ns / 1e6:g} ms of their stamp: skipped")

