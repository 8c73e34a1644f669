"""What the user named as a stream's input, and the one function that turns it into a source.

A `SourceSpec` is the single stream's --video / --right / --bag / --camera (with a bag's topics), or one line of
--videos' list (its output name and --gt beside it): checked where it is made, so a command that names its input
twice, or a bag's topics without a bag, is refused before anything is read. `open_source` makes the `StereoSource`
it names, unopened: `with source:` opens it (source.py). Which class it will be, and so its `Delivery`, is known
from the spec alone (`source_class`): what resume asks before anything is opened.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from recsm_export.errors import RunError
from recsm_export.runtime.runner_options import option

from .source import StereoSource
from .sources import ImageFolders, SideBySideVideo, VideoPair, is_ros_bag


INPUT, ROS = "Input", "ROS"


class SourceSpecError(RunError, ValueError):
    """A stream's input named in a way that names no one source; the message says how to name it."""


@dataclass(frozen=True)
class SourceSpec:
    """One stream's input; its fields are recsm-run's input options (with their help)."""

    name: str = option("", "its output folder inside a --videos job's --out", cli=False)
    video: str | None = option(None, "side-by-side video, left video (with --right), a folder of left/right images, or a "
                               "bag", "--video", panel=INPUT, enables=True, one_stream=True)
    right: str | None = option(None, "right-view video when --video is the left view", "--right", panel=INPUT,
                               enables=True, one_stream=True)
    gt: str | None = option(None, "KITTI ground-truth PNGs for its frames (a --videos line's --gt)", cli=False)
    camera: str | None = option(None, "a live side-by-side stereo camera: a V4L2 index or device (0, /dev/video2) or a "
                                "stream URL (rtsp://, udp://, http:// MJPEG); the newest frame is stepped, the others "
                                "dropped and counted; Ctrl-C or --max-frames ends it", "--camera", panel=INPUT,
                                enables=True, one_stream=True)
    bag: str | None = option(None, "a ROS 1 .bag or ROS 2 bag folder (.db3 or .mcap) with left and right image topics; "
                             "their CameraInfo, when present, is the rig", "--bag", panel=ROS, enables=True, one_stream=True)
    left_topic: str | None = option(None, "with --bag: the left image topic (default: the one left/right pair in the bag)",
                                    "--left-topic", panel=ROS)
    right_topic: str | None = option(None, "with --bag: the right image topic", "--right-topic", panel=ROS)
    stamp_tolerance_ms: float = option(10.0, "with --bag: left and right images pair when their header stamps are this "
                                       "close", "--stamp-tolerance-ms", min=0.0, panel=ROS)

    def __post_init__(self) -> None:
        inputs = [flag for flag, value in (("--video", self.video), ("--bag", self.bag), ("--camera", self.camera))
                  if value is not None]
        if len(inputs) != 1:
            raise SourceSpecError("name the input once: --video PATH, --bag PATH or --camera DEVICE (one stream), or --videos "
                                  f"LIST_OR_DIR (many){'; got ' + ', '.join(inputs) if inputs else ''}")
        if self.right is not None and self.video is None:
            raise SourceSpecError("--right is the right view of --video: give --video LEFT --right RIGHT")
        bag_only = [flag for flag, value in (("--left-topic", self.left_topic), ("--right-topic", self.right_topic))
                    if value is not None]
        if bag_only and not self.is_bag:
            raise SourceSpecError(f"{', '.join(bag_only)} belong to a bag input (--bag PATH)")

    @property
    def is_bag(self) -> bool:
        """--bag, or a --video that is a .bag file or a ROS 2 bag's folder."""
        return self.bag is not None or (self.video is not None and self.right is None and is_ros_bag(Path(self.video)))

    def source_class(self) -> type[StereoSource]:
        if self.camera is not None:
            from .live_camera import LiveCamera

            return LiveCamera
        if self.is_bag:
            from .ros_bag import RosBag  # imported here: reading a bag needs the ros extra

            return RosBag
        if self.right is not None:
            return VideoPair
        return ImageFolders if Path(self.video).is_dir() else SideBySideVideo

    def to_dict(self) -> dict:
        """What job.json records of a --videos source."""
        return {"name": self.name, "video": self.video, "right": self.right, "gt": self.gt}

    def inputs(self) -> tuple[Path, ...]:
        """The files and folders it reads (never inside what --overwrite replaces)."""
        return tuple(Path(p) for p in (self.video, self.right, self.bag, self.gt) if p)


def open_source(spec: SourceSpec) -> StereoSource:
    """The source `spec` names, not yet opened (`with source:` opens it)."""
    kind = spec.source_class()
    if spec.camera is not None:
        return kind(spec.camera)
    if spec.is_bag:
        return kind(Path(spec.bag or spec.video), spec.left_topic, spec.right_topic, spec.stamp_tolerance_ms)
    if spec.right is not None:
        return kind(Path(spec.video), Path(spec.right))
    return kind(Path(spec.video))
