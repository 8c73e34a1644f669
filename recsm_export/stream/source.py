"""The source protocol of recsm-run: a stereo stream yields one FrameRecord per pair, whatever it reads.

Videos, image folders (sources.py), ROS bags (ros_bag.py), live cameras (live_camera.py) and a ROS 2 graph's
subscriptions (ros2/subscription.py) are StereoSources: context managers that open their file, bag, device or
subscriptions in `__enter__` and release them in `__exit__`, and carry their `Delivery` (every frame, or the newest
one); the job reads records and never asks which kind it has. `open_source` (source_spec.py) makes one from what the
user named. This module imports no source.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from recsm_export.camera.rig import StereoCalibration
from recsm_export.errors import RunError


@dataclass(frozen=True)
class FrameStamp:
    """Where a stereo pair came from in a bag: its left image's header (stamp, frame_id) and its time in the bag."""

    sec: int
    nanosec: int
    frame_id: str
    bag_time: int  # ns


@dataclass(frozen=True)
class FrameRecord:
    """One stereo pair as a source yields it."""

    index: int
    left: np.ndarray  # HxWx3 uint8 RGB
    right: np.ndarray
    captured: float | None = None  # a live source: time.perf_counter() when the pair was read
    stamp: FrameStamp | None = None  # the source's own stamp (a bag's header), None where it has none
    calibration: StereoCalibration | None = None  # a live ROS 2 pair's rig, from its CameraInfo (which can change)
    stream: int = 0  # a live ROS 2 pair's stream: a new one where the stamps jumped (ros2/continuity.py)


class StreamError(RunError, ValueError):
    """Input that cannot be read as stereo frames; the message names the file and the problem."""


@dataclass
class StreamProblems:
    truncated_at: int | None = None  # index of the first frame that failed to decode
    truncated_detail: str = ""
    length_mismatch: tuple[int, int] | None = None  # (left frames, right frames)
    others: list[str] = field(default_factory=list)  # what a source describes itself (a bag's frames without a partner)


def bgr_to_rgb(frame_bgr: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class Delivery:
    """How a source's frames reach the runner. Every frame: the reader queues them all, in order, at the lowest
    priority (decoding waits for the cores inference leaves), `--max-frames` counts the source's frames, and a
    stopped run can be resumed. The newest frame: frames come at the source's own rate, the reader keeps one, the
    newest, dropping (and counting) the others, at its own priority so that frame stays fresh; `--max-frames`
    counts stepped frames, and there is nothing to resume (the frames are gone)."""

    name: str
    newest_only: bool

    @property
    def resumable(self) -> bool:
        return not self.newest_only


EVERY_FRAME = Delivery("every frame", newest_only=False)
NEWEST_FRAME = Delivery("newest frame", newest_only=True)


class StereoSource:
    """What recsm-run reads from: a context manager (`with source:` opens it, and releases what it holds on the way
    out) whose iteration yields one FrameRecord per stereo pair, in order. `delivery`, `frame_size`, `fps`,
    `calibration` (the rig where the source carries it) and `stamps` (whether records carry the source's own stamp)
    describe it, so the job never asks what kind of source it has. `kind` and `inputs` are known before it opens."""

    kind = ""
    delivery = EVERY_FRAME
    fps = 10.0
    frame_size: tuple[int, int] | None = None  # (h, w) of a view, once open
    calibration: StereoCalibration | None = None  # the rig, where the source carries it (a bag's CameraInfo)
    inputs: tuple[Path, ...] = ()  # the files or folders it reads (what a resumed run must still read)
    stamps = False  # records carry the source's own stamp (a bag's header): what an output bag is dated by
    recorded_as = None  # a bag's format (ros_bag.BagFormat): what an output bag is written as unless asked otherwise

    def __init__(self):
        self.problems = StreamProblems()
        self.notes: list[str] = []  # what the user should know that is not a problem of the run (a bag without a rig)
        self._opened = False

    def __enter__(self) -> "StereoSource":
        if not self._opened:  # entered again (a caller's `with` around the job's): opened once
            self.open()
            self._opened = True
        return self

    def __exit__(self, *exc) -> None:
        if self._opened:
            self._opened = False
            self.close()

    def open(self) -> None:
        """Open what it reads (StreamError when it cannot be read as stereo frames); the description is known after."""

    def close(self) -> None:
        """Release what `open` took."""

    def __iter__(self) -> Iterator[FrameRecord]:
        raise NotImplementedError

    def frame_name(self, index: int) -> str:
        """What ground truth for this frame is called (its file stem): the frame number for videos."""
        return f"{index:06d}"

    def known_names(self) -> list[str] | None:
        """Every frame's name when the source knows them up front (None for a video)."""
        return None


