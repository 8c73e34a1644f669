"""recsm-run's outputs, one class per format: a new format is one more class.

Every sink writes each frame's file whole (a temporary name, fsync, rename), so a kill or a full
disk never leaves a truncated file under a real name; videos are written under a temporary name
and renamed when the run closes them.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recsm_export.files.disparity_io import write_kitti_png, write_png
from recsm_export.files.staging import write_file_atomically
from recsm_export.camera.rig import StereoCalibration
from recsm_export.runtime.depth import depth_from_disparity, depth_png_millimetres, point_cloud, write_ply


def colorize(values: np.ndarray, scale_max: float) -> np.ndarray:
    """Perceptually uniform colour map (inferno) over a fixed 0..scale_max range -> BGR uint8 (NaN as 0)."""
    normalized = np.nan_to_num(np.clip(values / max(scale_max, 1e-6), 0, 1), nan=0.0)
    return cv2.applyColorMap((normalized * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)


@dataclass(frozen=True)
class FrameResult:
    """One frame as every output receives it. `disparity` is NaN where the run does not trust a pixel
    (confidence below --min-confidence); each output writes those pixels in its own format's convention."""

    index: int
    left: np.ndarray  # HxWx3 uint8 RGB, as the runner saw it
    disparity: np.ndarray  # HxW float32 px, NaN = not kept
    confidence: np.ndarray | None = None  # HxW float32 in 0..1; None for bundles without one
    stamp: object = None  # the source's own stamp (source.FrameStamp of a bag), None where it has none
    calibration: StereoCalibration | None = None  # the rig of this frame where it can change (a live ROS 2 pair's)


class Sink:
    """Receives every frame in order; `close` finishes what it writes."""

    def write(self, frame: FrameResult) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def missing_before(self, frames: int) -> list[Path]:
        """The files of frames 0..frames-1 that are not there (a resumed run's check; what is written once, whole, at
        the end, a video or a bag, is never resumed)."""
        return []


class _PerFrameFiles(Sink):
    def __init__(self, folder: Path, suffix: str):
        self.folder, self.suffix = Path(folder), suffix
        self.folder.mkdir(exist_ok=True)

    def path(self, index: int) -> Path:
        return self.folder / f"{index:06d}{self.suffix}"

    def written_for(self, frames: int) -> range:
        """The frames among 0..frames-1 that have a file."""
        return range(frames)

    def missing_before(self, frames: int) -> list[Path]:
        return [self.path(i) for i in self.written_for(frames) if not self.path(i).is_file()]


class _PngFiles(_PerFrameFiles):
    def __init__(self, folder: Path, compression: int):
        super().__init__(folder, ".png")
        self.compression = compression  # a zlib level (OutputOptions.png_compression)


class KittiPngSink(_PngFiles):
    """disp/NNNNNN.png: KITTI 16-bit disparity (x256, 0 = invalid)."""

    def __init__(self, out: Path, compression: int):
        super().__init__(out / "disp", compression)

    def write(self, frame):
        write_kitti_png(self.path(frame.index), frame.disparity, compression=self.compression)  # NaN -> 0, KITTI's invalid


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


class NpySink(_PerFrameFiles):
    """npy/NNNNNN.npy: float32 disparity in pixels, NaN where not kept."""

    def __init__(self, out: Path):
        super().__init__(out / "npy", ".npy")

    def write(self, frame):
        write_file_atomically(self.path(frame.index), _npy_bytes(frame.disparity))


class ConfidencePngSink(_PngFiles):
    """confidence/NNNNNN.png: uint16, confidence x 65535 (the probability that the disparity is within KITTI's rule)."""

    def __init__(self, out: Path, compression: int):
        super().__init__(out / "confidence", compression)

    def write(self, frame):
        write_png(self.path(frame.index), confidence_png(frame.confidence), self.compression)


def confidence_png(confidence: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(confidence, 0.0, 1.0) * 65535).astype(np.uint16)


class ConfidenceNpySink(_PerFrameFiles):
    """confidence/NNNNNN.npy: float32 confidence in 0..1."""

    def __init__(self, out: Path):
        super().__init__(out / "confidence", ".npy")

    def write(self, frame):
        write_file_atomically(self.path(frame.index), _npy_bytes(frame.confidence.astype(np.float32)))


def _depth(disparity: np.ndarray, calibration: StereoCalibration) -> np.ndarray:
    return depth_from_disparity(disparity, calibration.fx, calibration.baseline)


class DepthPngSink(_PngFiles):
    """depth/NNNNNN.png: 16-bit depth in millimetres, 0 = invalid."""

    def __init__(self, out: Path, calibration: StereoCalibration, compression: int):
        super().__init__(out / "depth", compression)
        self.calibration = calibration

    def write(self, frame):
        depth = depth_png_millimetres(_depth(frame.disparity, self.calibration))  # not kept: 0
        write_png(self.path(frame.index), depth, self.compression)


class DepthNpySink(_PerFrameFiles):
    """depth_npy/NNNNNN.npy: float32 depth in metres, 0 = no depth (a disparity at or below 0), NaN = not kept."""

    def __init__(self, out: Path, calibration: StereoCalibration):
        super().__init__(out / "depth_npy", ".npy")
        self.calibration = calibration

    def write(self, frame):
        depth = _depth(frame.disparity, self.calibration)
        depth[np.isnan(frame.disparity)] = np.nan
        write_file_atomically(self.path(frame.index), _npy_bytes(depth))


class PointCloudSink(_PerFrameFiles):
    """ply/NNNNNN.ply every `every` frames: the valid pixels in metres, coloured by the left image."""

    def __init__(self, out: Path, calibration: StereoCalibration, every: int):
        super().__init__(out / "ply", ".ply")
        self.calibration, self.every = calibration, every

    def written_for(self, frames: int) -> range:
        return range(0, frames, self.every)

    def write(self, frame):
        if frame.index % self.every == 0:  # pixels not kept (NaN) have no point
            points, colours = point_cloud(frame.disparity, self.calibration.q, colours=frame.left)
            write_ply(self.path(frame.index), points, colours)


class _VideoSink(Sink):
    """A video of the left frame beside a colourised map, renamed into place when closed."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = Path(path), fps
        self.temporary = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.video = None
        self.scale = None

    def picture(self, disparity: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def write(self, frame):
        picture = self.picture(frame.disparity)
        picture[np.isnan(frame.disparity)] = 0  # not kept: dark
        side_by_side = np.concatenate([cv2.cvtColor(frame.left, cv2.COLOR_RGB2BGR), picture], axis=1)
        if self.video is None:
            height, width = side_by_side.shape[:2]
            self.video = cv2.VideoWriter(str(self.temporary), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (width, height))
            if not self.video.isOpened():
                raise OSError(f"{self.path}: cannot open an mp4v video writer")
        self.video.write(side_by_side)

    def close(self) -> None:
        if self.video is not None:
            self.video.release()
            os.replace(self.temporary, self.path)


class PreviewSink(_VideoSink):
    """preview.mp4: disparity on one colour scale, fixed by the first frame (its 99th percentile, +25 %)."""

    def __init__(self, out: Path, fps: float):
        super().__init__(out / "preview.mp4", fps)

    def picture(self, disparity):
        if self.scale is None:
            finite = disparity[np.isfinite(disparity)]
            self.scale = float(np.percentile(finite, 99) * 1.25) if finite.size else 1.0
        return colorize(disparity, self.scale)


class DepthPreviewSink(_VideoSink):
    """depth_preview.mp4: nearness (near is bright) relative to the first frame's 95th-percentile depth."""

    def __init__(self, out: Path, fps: float, calibration: StereoCalibration):
        super().__init__(out / "depth_preview.mp4", fps)
        self.calibration = calibration

    def picture(self, disparity):
        depth = _depth(disparity, self.calibration)
        if self.scale is None:
            valid = depth[depth > 0]
            self.scale = float(np.percentile(valid, 95)) if valid.size else 1.0
        nearness = np.where(depth > 0, self.scale / np.maximum(depth, 1e-6), 0.0)
        return colorize(nearness, 4.0)
