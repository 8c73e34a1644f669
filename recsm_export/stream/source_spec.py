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

from .source import StereoSource
from .sources import ImageFolders, SideBySideVideo, VideoPair, is_ros_bag


class SourceSpecError(RunError, ValueError):
    """A stream's input named in a way that names no one source; the message says how to name it."""


@dataclass(frozen=True)
class SourceSpec:
    name: str = ""  # its output folder inside a --videos job's --out ("" for the single stream)
    video: str | None = None  # a side-by-side video, the left video (with right), image folders, or a bag
    right: str | None = None
    gt: str | None = None  # KITTI ground-truth PNGs for its frames
    camera: str | None = None  # a live side-by-side camera: a V4L2 index or device, or a stream URL
    bag: str | None = None  # a ROS 1 .bag or a ROS 2 bag's folder
    left_topic: str | None = None  # a bag's stereo pair (None: the one left/right pair in it)
    right_topic: str | None = None
    stamp_tolerance_ms: float = 10.0  # a bag's left and right images pair when their stamps are this close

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
