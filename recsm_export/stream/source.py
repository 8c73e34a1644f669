"""The source protocol of recsm-run: a stereo stream yields one FrameRecord per pair, whatever it reads.

Videos, image folders (sources.py), ROS bags (ros_bag.py) and live cameras (live_camera.py) are StereoSources;
the job reads records and never asks which kind it has. This module imports no source.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from recsm_export.camera.calibration import StereoCalibration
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


class StereoSource:
    """What recsm-run reads from: iterating yields one FrameRecord per stereo pair, in order. `frame_size`, `fps`,
    `calibration` (the rig where the source carries it) and `stamps` (whether records carry the source's own stamp)
    describe it, so the job never asks what kind of source it has."""

    kind = ""
    fps = 10.0
    calibration: StereoCalibration | None = None  # the rig, where the source carries it (a bag's CameraInfo)
    live = False  # a camera: frames come at its rate, the runner takes the newest (live_camera.py)
    inputs: tuple[Path, ...] = ()  # the files or folders it reads (what a resumed run must still read)
    stamps = False  # records carry the source's own stamp (a bag's header): what an output bag is dated by

    def __init__(self):
        self.problems = StreamProblems()
        self.notes: list[str] = []  # what the user should know that is not a problem of the run (a bag without a rig)

    def __iter__(self) -> Iterator[FrameRecord]:
        raise NotImplementedError

    def frame_name(self, index: int) -> str:
        """What ground truth for this frame is called (its file stem): the frame number for videos."""
        return f"{index:06d}"

    def known_names(self) -> list[str] | None:
        """Every frame's name when the source knows them up front (None for a video)."""
        return None


