"""Stereo files for recsm-run: a side-by-side video, a pair of videos, or image folders (`open_source` in
source_spec.py picks the source the user named). Each is a `StereoSource` (source.py), opened by `with`, and yields
FrameRecords, recording the problems it met without losing the frames before them: `truncated_at` (a frame that
failed to decode mid-stream) and `length_mismatch` (left and right of different lengths; the common frames are used).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from .coded_size import CodedSizeWatch
from .source import FrameRecord, StereoSource, StreamError, StreamProblems, bgr_to_rgb

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff"}
FOLDER_LAYOUTS = (("left", "right"), ("image_2", "image_3"))


DECODER_THREADS = 1  # 0: OpenCV's default (one per core)


class _Video:
    """An open video: its first frame decoded, released by `release` (or when its frames end)."""

    def __init__(self, path: Path):
        if not path.exists():
            raise StreamError(f"{path}: no such file")
        if not path.is_file():
            raise StreamError(f"{path}: not a file")
        if not os.access(path, os.R_OK):
            raise StreamError(f"{path}: not readable (permission denied)")
        self.path = path
        # Decoded on the reader's thread alone (FFmpeg's own threads would run at the main thread's priority; see
        # side_threads.py), so the decoding waits for the cores inference leaves.
        self.capture = cv2.VideoCapture(str(path), cv2.CAP_ANY, [cv2.CAP_PROP_N_THREADS, DECODER_THREADS])
        ok, first = self.capture.read() if self.capture.isOpened() else (False, None)
        if not ok or first is None:
            self.capture.release()
            raise StreamError(f"{path}: not a readable video (OpenCV could not decode a first frame)")
        self.first = first
        self.declared = int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.fps = float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0) or 10.0

    def release(self) -> None:
        self.capture.release()

    def frames(self, problems: StreamProblems) -> Iterator[np.ndarray]:
        """Every decoded frame, until one fails to decode or its packet declares another size (OpenCV would hand it
        back scaled to the first size: coded_size.py); either is recorded in `problems`."""
        width, height = self.first.shape[1], self.first.shape[0]
        watch = CodedSizeWatch(self.path, (width, height))
        frame, index = self.first, 0
        try:
            while True:
                changed = watch.next_changed()
                if changed is not None:
                    self._stop_at(problems, index, f"{self.path.name}: frame {index} is {changed[0]}x{changed[1]}, frame 0 "
                                                   f"was {width}x{height}: the video changed resolution")
                    break
                yield frame
                index += 1
                ok, frame = self.capture.read()
                if not ok or frame is None:
                    if self.declared and index < self.declared:
                        self._stop_at(problems, index, f"{self.path.name}: frame {index} of {self.declared} failed to decode")
                    break
        finally:
            watch.close()
            self.capture.release()

    @staticmethod
    def _stop_at(problems: StreamProblems, index: int, detail: str) -> None:
        """The first bad frame of either view is where the pair stops."""
        if problems.truncated_at is None or index < problems.truncated_at:
            problems.truncated_at, problems.truncated_detail = index, detail


class SideBySideVideo(StereoSource):
    kind = "side-by-side video"

    def __init__(self, path: Path):
        super().__init__()
        self.path = Path(path)
        self.inputs = (self.path,)

    def open(self) -> None:
        self.video = _Video(self.path)
        self.fps = self.video.fps
        h, w = self.video.first.shape[:2]
        if w % 2:  # the video dropped with this source: OpenCV releases it
            raise StreamError(f"{self.path}: side-by-side width {w} is odd, so it cannot be split into equal left/right halves")
        self.frame_size = (h, w // 2)

    def close(self) -> None:
        self.video.release()

    def __iter__(self):
        half = self.frame_size[1]
        for index, frame in enumerate(self.video.frames(self.problems)):
            yield FrameRecord(index, bgr_to_rgb(frame[:, :half]), bgr_to_rgb(frame[:, half:]))


class VideoPair(StereoSource):
    kind = "video pair"

    def __init__(self, left: Path, right: Path):
        super().__init__()
        self.inputs = (Path(left), Path(right))

    def open(self) -> None:
        left, right = self.inputs
        self.left = _Video(left)
        try:
            self.right = _Video(right)
        except StreamError:
            self.left.release()
            raise
        self.fps = self.left.fps
        if self.left.first.shape != self.right.first.shape:
            self.close()
            raise StreamError(f"left {left} is {self.left.first.shape[1]}x{self.left.first.shape[0]}, "
                              f"right {right} is {self.right.first.shape[1]}x{self.right.first.shape[0]}: sizes must match")
        self.frame_size = self.left.first.shape[:2]

    def close(self) -> None:
        self.left.release()
        self.right.release()

    def __iter__(self):
        """Pairs until either view ends; then the frames the other still holds are counted (demuxed, not decoded):
        containers can declare a frame count other than what they hold, so only what is read counts."""
        lefts, rights = self.left.frames(self.problems), self.right.frames(self.problems)
        index = 0
        while True:
            l, r = next(lefts, None), next(rights, None)
            if l is None or r is None:
                break
            yield FrameRecord(index, bgr_to_rgb(l), bgr_to_rgb(r))
            index += 1
        if (l is None) != (r is None) and self.problems.truncated_at is None:  # a view that stopped early is said so
            longer = self.left if r is None else self.right
            extra = 1
            while longer.capture.grab():
                extra += 1
            self.problems.length_mismatch = (index, index + extra) if l is None else (index + extra, index)
        lefts.close()
        rights.close()


class ImageFolders(StereoSource):
    """left/ + right/ (or KITTI's image_2/ + image_3/): a left image and the right one of the same name are a pair, never
    the images at the same position (one missing file would pair every later left with the next frame's right). Images
    without a partner are skipped and named as a problem. Folders whose names share nothing (left0001.png beside
    right0001.png) pair by position."""

    kind = "image folders"

    def __init__(self, root: Path):
        super().__init__()
        self.root = Path(root)
        self.inputs = (self.root,)

    def open(self) -> None:
        root = self.root
        for left_name, right_name in FOLDER_LAYOUTS:
            if (root / left_name).is_dir() and (root / right_name).is_dir():
                break
        else:
            raise StreamError(f"{root}: expected left/ + right/ or image_2/ + image_3/ folders")
        self.left_files = _images(root / left_name)
        self.right_files = _images(root / right_name)
        if not self.left_files or not self.right_files:
            empty = root / (left_name if not self.left_files else right_name)
            raise StreamError(f"{empty}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self.pairs = self._pairs(left_name, right_name)
        first_l, first_r = _read_image(self.pairs[0][0]), _read_image(self.pairs[0][1])
        if first_l is None or first_r is None:
            raise StreamError(f"{self.pairs[0][0] if first_l is None else self.pairs[0][1]}: not a readable image")
        if first_l.shape != first_r.shape:
            raise StreamError(f"{self.pairs[0][0].name}: left is {first_l.shape[1]}x{first_l.shape[0]}, "
                              f"right is {first_r.shape[1]}x{first_r.shape[0]}: sizes must match")
        self.frame_size = first_l.shape[:2]

    def _pairs(self, left_name: str, right_name: str) -> list[tuple[Path, Path]]:
        rights = {p.stem: p for p in self.right_files}
        lefts = {p.stem for p in self.left_files}
        if not lefts & set(rights):  # two naming schemes: only their order can pair them
            if len(self.left_files) != len(self.right_files):
                self.problems.length_mismatch = (len(self.left_files), len(self.right_files))
            return list(zip(self.left_files, self.right_files))
        alone = [(left_name, [p.name for p in self.left_files if p.stem not in rights], right_name),
                 (right_name, [p.name for p in self.right_files if p.stem not in lefts], left_name)]
        for side, names, other in alone:
            if names:
                listed = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
                self.problems.others.append(f"{side}/ {listed}: no image of the same name in {other}/, skipped "
                                            f"({len(names)} frame(s) without a partner)")
        return [(p, rights[p.stem]) for p in self.left_files if p.stem in rights]

    def frame_name(self, index: int) -> str:
        return self.pairs[index][0].stem

    def known_names(self) -> list[str]:
        return [left.stem for left, _ in self.pairs]

    def __iter__(self):
        for index, (lf, rf) in enumerate(self.pairs):
            l, r = _read_image(lf), _read_image(rf)
            if l is None or r is None:
                self.problems.truncated_at = index
                self.problems.truncated_detail = f"{(lf if l is None else rf).name}: frame {index} is not a readable image"
                return
            if l.shape != r.shape or l.shape[:2] != self.frame_size:
                self.problems.truncated_at = index
                self.problems.truncated_detail = f"frame {index} ({lf.name}) has a different size from frame 0"
                return
            yield FrameRecord(index, bgr_to_rgb(l), bgr_to_rgb(r))


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def _read_image(path: Path):
    """BGR uint8, or None if the file cannot be decoded."""
    return cv2.imread(str(path), cv2.IMREAD_COLOR)


def is_ros_bag(path: Path) -> bool:
    """A ROS 1 .bag file or a ROS 2 bag's folder (its metadata.yaml)."""
    path = Path(path)
    return (path.is_file() and path.suffix == ".bag") or (path.is_dir() and (path / "metadata.yaml").is_file())
