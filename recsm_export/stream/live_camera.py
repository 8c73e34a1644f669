"""A live stereo camera: side-by-side frames from a V4L2 device (`0`, `/dev/video2`) or a network stream
(anything OpenCV's FFmpeg backend opens: RTSP, UDP, HTTP MJPEG).

A camera delivers frames at its own rate whether the network keeps up or not. This source yields every frame
it reads, each with its capture time; recsm-run's reader hands the runner only the newest one and counts
the others as dropped, so the runner always steps on the latest pair and nothing queues up behind it.
"""

from __future__ import annotations

import os
import stat
import threading
import time

import cv2
import numpy as np

from .coded_size import CodedSizeWatch
from .source import NEWEST_FRAME, FrameRecord, StereoSource, StreamError, bgr_to_rgb


class LiveCamera(StereoSource):
    kind = "live camera"
    delivery = NEWEST_FRAME  # the reader keeps only the newest frame

    def __init__(self, device: str, open_timeout_s: float = 10.0):
        super().__init__()
        self.device, self.open_timeout_s = device, open_timeout_s
        self.frames_read = 0
        self.size_watch = None

    def open(self) -> None:
        device, open_timeout_s = self.device, self.open_timeout_s
        self.capture, first, self.raw_jpeg = self._open(device, open_timeout_s)
        if first is None:
            raise StreamError(f"--camera {device}: no frame from it (not a camera index or device, or a stream OpenCV "
                              f"cannot open within {open_timeout_s:g} s)")
        self.first, self.first_time = first, time.perf_counter()
        h, w = first.shape[:2]
        if w % 2:
            self.capture.release()
            raise StreamError(f"--camera {device}: side-by-side width {w} is odd, so it cannot be split into equal left/right halves")
        self.frame_size = (h, w // 2)
        self.fps = float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0) or 30.0
        # A stream read from a file (an MPEG-TS recording) is decoded at its first size whatever it holds; its packets
        # say when the size changes (coded_size.py). The first packet goes with the frame already read.
        self.size_watch = CodedSizeWatch(device, (w, h)) if not self.raw_jpeg and os.path.isfile(device) else None
        if self.size_watch is not None:
            self.size_watch.next_changed()

    def close(self) -> None:
        self.capture.release()
        if self.size_watch is not None:
            self.size_watch.close()

    @staticmethod
    def _open(device: str, timeout_s: float):
        """(capture, first frame or None, whether frames arrive as JPEG packets). Opened on a thread of its own: FFmpeg's
        open of a device nobody writes to (a FIFO, a dead host) blocks before OpenCV's timeout applies, where neither
        the timeout nor Ctrl-C would reach it; here both do (a KeyboardInterrupt while waiting propagates)."""
        target = int(device) if device.isdigit() else device
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(timeout_s * 1000), cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(timeout_s * 1000)]
        opened: dict = {}

        def open_and_read() -> None:
            capture = cv2.VideoCapture(target, cv2.CAP_ANY, params)
            raw = False
            if capture.isOpened() and capture.getBackendName() == "FFMPEG" and _fourcc(capture) == "MJPG":
                # OpenCV scales every decoded frame to the stream's first size, so a camera that changes resolution
                # would go unnoticed; the JPEG packets themselves, decoded here, keep their own size.
                raw = bool(capture.set(cv2.CAP_PROP_FORMAT, -1))
            ok, frame = capture.read() if capture.isOpened() else (False, None)
            frame = _decoded(frame, raw) if ok else None
            opened.update(capture=capture, frame=frame, raw=raw)
            if frame is None:
                capture.release()

        worker = threading.Thread(target=open_and_read, daemon=True)
        worker.start()
        try:
            worker.join(timeout_s + 2.0)  # OpenCV's own timeouts end most opens first; this ends the ones they cannot
        finally:  # on Ctrl-C too: the process's exit would wait on the same lock
            if worker.is_alive() and _is_fifo(device):
                # A thread blocked in FFmpeg's open holds OpenCV's video I/O lock: every later VideoCapture or
                # VideoWriter of this process would wait on it for ever. A writer that opens and closes the FIFO at
                # once lets that open return, and FFmpeg then reads an empty stream and gives up.
                _open_and_close_for_writing(device)
                worker.join(2.0)
        if worker.is_alive():  # still blocked in FFmpeg: left behind (a daemon thread), the run refused
            return None, None, False
        return opened["capture"], opened["frame"], opened["raw"]

    def __iter__(self):
        half, frame, captured, index = self.frame_size[1], self.first, self.first_time, 0
        try:
            while True:
                self.frames_read = index + 1
                yield FrameRecord(index, bgr_to_rgb(frame[:, :half]), bgr_to_rgb(frame[:, half:]), captured=captured)
                ok, frame = self.capture.read()
                captured, index = time.perf_counter(), index + 1
                frame = _decoded(frame, self.raw_jpeg) if ok else None
                if frame is None:
                    self.problems.others.append(f"the camera stopped delivering frames after {index} frame(s)")
                    return
                declared = self.size_watch.next_changed() if self.size_watch is not None else None
                width, height = declared or (frame.shape[1], frame.shape[0])
                if (height, width) != (self.frame_size[0], 2 * half):
                    self.problems.truncated_at = index
                    self.problems.truncated_detail = (f"frame {index} of the camera is {width}x{height}, frame 0 "
                                                      f"was {2 * half}x{self.frame_size[0]}: the camera changed resolution")
                    return
        finally:
            self.capture.release()
            if self.size_watch is not None:
                self.size_watch.close()


def _is_fifo(device: str) -> bool:
    try:
        return stat.S_ISFIFO(os.stat(device).st_mode)
    except (OSError, ValueError):
        return False


def _open_and_close_for_writing(path: str) -> None:
    try:
        os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))  # succeeds because a reader is waiting on it
    except OSError:
        pass  # the reader went meanwhile: nothing to release


def _fourcc(capture) -> str:
    code = int(capture.get(cv2.CAP_PROP_FOURCC) or 0)
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))


def _decoded(frame, raw_jpeg: bool):
    """The BGR frame; from a raw JPEG packet, decoded at its own size (None if it does not decode)."""
    if frame is None or not raw_jpeg:
        return frame
    return cv2.imdecode(np.asarray(frame, np.uint8).reshape(-1), cv2.IMREAD_COLOR)

