"""A live stereo camera: side-by-side frames from a V4L2 device (`0`, `/dev/video2`) or a network stream
(anything OpenCV's FFmpeg backend opens: RTSP, UDP, HTTP MJPEG).

A camera delivers frames at its own rate whether the network keeps up or not. This source yields every frame
it reads, each with its capture time; recsm-run's reader hands the runner only the newest one and counts
the others as dropped, so the runner always steps on the latest pair and nothing queues up behind it.
"""

from __future__ import annotations

import time

import cv2

from .source import FrameRecord, StereoSource, StreamError, bgr_to_rgb


class LiveCamera(StereoSource):
    kind = "live camera"
    live = True  # the reader keeps only the newest frame

    def __init__(self, device: str, open_timeout_s: float = 10.0):
        super().__init__()
        self.device = device
        target = int(device) if device.isdigit() else device
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(open_timeout_s * 1000), cv2.CAP_PROP_READ_TIMEOUT_MSEC,
                  int(open_timeout_s * 1000)]
        self.capture = cv2.VideoCapture(target, cv2.CAP_ANY, params)
        ok, first = self.capture.read() if self.capture.isOpened() else (False, None)
        if not ok or first is None:
            self.capture.release()
            raise StreamError(f"--camera {device}: no frame from it (not a camera index or device, or a stream OpenCV "
                              f"cannot open within {open_timeout_s:g} s)")
        self.first, self.first_time = first, time.perf_counter()
        h, w = first.shape[:2]
        if w % 2:
            self.capture.release()
            raise StreamError(f"--camera {device}: side-by-side width {w} is odd, so it cannot be split into equal left/right halves")
        self.frame_size = (h, w // 2)
        self.fps = float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0) or 30.0
        self.frames_read = 0

    def __iter__(self):
        half, frame, captured, index = self.frame_size[1], self.first, self.first_time, 0
        try:
            while True:
                self.frames_read = index + 1
                yield FrameRecord(index, bgr_to_rgb(frame[:, :half]), bgr_to_rgb(frame[:, half:]), captured=captured)
                ok, frame = self.capture.read()
                captured, index = time.perf_counter(), index + 1
                if not ok or frame is None:
                    self.problems.others.append(f"the camera stopped delivering frames after {index} frame(s)")
                    return
                if frame.shape[:2] != (self.frame_size[0], 2 * half):
                    self.problems.truncated_at = index
                    self.problems.truncated_detail = f"frame {index} of the camera has another size than frame 0"
                    return
        finally:
            self.capture.release()
