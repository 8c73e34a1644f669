"""A live view in Foxglove: a WebSocket server (the `foxglove` extra, PyPI foxglove-sdk) on 127.0.0.1 unless told
otherwise, publishing each frame in Foxglove's own schemas, so Foxglove shows them without ROS:

- `/recsm/left`: the left image, `foxglove.RawImage` rgb8;
- `/recsm/disparity`: the disparity colourised (inferno over a scale the first frame fixes; pixels not kept dark),
  `foxglove.RawImage` rgb8;
- `/recsm/confidence`: the confidence as grey, `foxglove.RawImage` mono8 (x 255), where the bundle has one;
- `/recsm/points`: the kept pixels with a depth, `foxglove.PointCloud` (x, y, z float32, red, green, blue uint8) in the
  left camera's frame, where the rig is known.

A viewer never slows the stream: `write` hands the frame to this sink's own thread and returns (a frame the thread
has not taken when the next one comes is replaced: dropped to the viewer, counted), the thread sends at most
MAX_RATE_HZ frames a second, nothing is encoded while no viewer subscribes, and the server keeps a short backlog per
client, dropping a slow client's oldest messages.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from recsm_export.camera.rig import StereoCalibration
from recsm_export.extras import require_extra
from recsm_export.runtime.depth import point_cloud
from recsm_export.runtime.runner_options import OptionError, option

from .sinks import FrameResult, Sink, colorize

DEFAULT_PORT = 8765  # Foxglove's own default
BACKLOG = 8  # messages kept per client before its oldest are dropped
MAX_RATE_HZ = 30.0  # a live view needs no more; the encoding it saves is the pipeline's CPU
STOP_WAIT_S = 0.1  # how long the run's end waits for the last frame to go out and the server to stop
CHANNELS = {"left": "/recsm/left", "disparity": "/recsm/disparity", "confidence": "/recsm/confidence", "points": "/recsm/points"}


@dataclass(frozen=True)
class FoxgloveOptions:
    """recsm-run's and recsm-ros2's --foxglove: given (a port), the live view is served."""

    port: int = option(DEFAULT_PORT, f"also serve a Foxglove live view on this port (alone: {DEFAULT_PORT}; 0: any free "
                       "port): left image, disparity, confidence, point cloud (with the rig)", "--foxglove",
                       metavar="[PORT]", enables=True)
    host: str = option("127.0.0.1", "the address the Foxglove live view binds", "--foxglove-host")

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise OptionError("port", f"--foxglove takes a TCP port 0..65535, got {self.port!r}")


class FoxgloveSink(Sink):
    def __init__(self, options: FoxgloveOptions, calibration: StereoCalibration | None = None, frame_id: str = "left_camera"):
        """calibration: the rig when it is fixed for the run (recsm-run's); a frame's own (a live ROS 2 pair's) wins."""
        require_extra("foxglove", "--foxglove")
        import foxglove
        from foxglove.channels import PointCloudChannel, RawImageChannel

        self.calibration, self.frame_id = calibration, frame_id
        try:
            self.server = foxglove.start_server(name="recsm", host=options.host, port=options.port, message_backlog_size=BACKLOG)
        except Exception as error:  # the SDK's own error type: a port in use, an address not on this machine
            raise OSError(f"--foxglove: cannot serve on {options.host}:{options.port} ({error})") from error
        self.host, self.port = options.host, self.server.port
        self.channels = {name: (PointCloudChannel if name == "points" else RawImageChannel)(topic)
                         for name, topic in CHANNELS.items()}
        self.scale = None
        self.sent, self.dropped = 0, 0
        self.error: BaseException | None = None
        self._slot: FrameResult | None = None
        self._wake = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._serve, name="foxglove", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def viewers(self) -> bool:
        return any(channel.has_sinks() for channel in self.channels.values())

    def write(self, frame: FrameResult) -> None:
        # Never a call into the SDK here: while a stalled client's queue is full the SDK's calls wait, and this is the
        # pipeline's thread. Whether anyone watches is the sink's own thread's question.
        with self._wake:
            if self._slot is not None:
                self.dropped += 1
            self._slot = frame
            self._wake.notify()

    def _serve(self) -> None:
        next_send = 0.0
        while True:
            wait = next_send - time.monotonic()
            if wait > 0 and not self._closing:  # a viewer is shown at most MAX_RATE_HZ: the frames between are dropped to it
                time.sleep(wait)
            with self._wake:
                while self._slot is None and not self._closing:
                    self._wake.wait()
                if self._slot is None:  # closing, and the last frame sent
                    return
                frame, self._slot = self._slot, None
            try:
                if not self.viewers():
                    continue
                self._send(frame)
                self.sent += 1
                next_send = time.monotonic() + 1.0 / MAX_RATE_HZ
            except Exception as error:  # a viewer's trouble is never the run's: the first one is kept for the report
                self.error = self.error or error

    def _send(self, frame: FrameResult) -> None:
        from foxglove.messages import (PackedElementField, PackedElementFieldNumericType, PointCloud, Pose, Quaternion,
                                       RawImage, Timestamp, Vector3)

        stamp = frame.stamp
        if stamp is not None:
            when = Timestamp(sec=int(stamp.sec), nsec=int(stamp.nanosec))
            log_time, frame_id = int(stamp.bag_time), stamp.frame_id or self.frame_id
        else:
            log_time = time.time_ns()
            when, frame_id = Timestamp(sec=log_time // 10**9, nsec=log_time % 10**9), self.frame_id

        def image(pixels: np.ndarray, encoding: str) -> RawImage:
            pixels = np.ascontiguousarray(pixels)
            return RawImage(timestamp=when, frame_id=frame_id, width=pixels.shape[1], height=pixels.shape[0], encoding=encoding,
                            step=pixels.shape[1] * (pixels.shape[2] if pixels.ndim == 3 else 1), data=pixels.tobytes())

        self.channels["left"].log(image(frame.left, "rgb8"), log_time=log_time)
        disparity = frame.disparity
        if self.scale is None:
            finite = disparity[np.isfinite(disparity)]
            self.scale = float(np.percentile(finite, 99) * 1.25) if finite.size else 1.0
        picture = cv2.cvtColor(colorize(disparity, self.scale), cv2.COLOR_BGR2RGB)
        picture[np.isnan(disparity)] = 0
        self.channels["disparity"].log(image(picture, "rgb8"), log_time=log_time)
        if frame.confidence is not None:
            grey = np.rint(np.clip(frame.confidence, 0, 1) * 255).astype(np.uint8)
            self.channels["confidence"].log(image(grey, "mono8"), log_time=log_time)
        rig = frame.calibration or self.calibration
        if rig is not None and self.channels["points"].has_sinks():
            points, colours = point_cloud(disparity, rig.q, colours=frame.left)
            rows = np.zeros(len(points), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                                          ("alpha", "u1")])
            rows["x"], rows["y"], rows["z"] = points[:, 0], points[:, 1], points[:, 2]
            rows["red"], rows["green"], rows["blue"], rows["alpha"] = colours[:, 0], colours[:, 1], colours[:, 2], 255
            numeric = PackedElementFieldNumericType
            fields = [PackedElementField(name=name, offset=offset, type=kind) for name, offset, kind in
                      (("x", 0, numeric.Float32), ("y", 4, numeric.Float32), ("z", 8, numeric.Float32), ("red", 12, numeric.Uint8),
                       ("green", 13, numeric.Uint8), ("blue", 14, numeric.Uint8), ("alpha", 15, numeric.Uint8))]
            origin = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
            self.channels["points"].log(PointCloud(timestamp=when, frame_id=frame_id, pose=origin, point_stride=16, fields=fields,
                                                   data=rows.tobytes()), log_time=log_time)

    def close(self) -> None:
        with self._wake:
            self._closing = True
            self._wake.notify()
        # The last frame's sending and the SDK's close and stop wait on every client's queue, for ever with a viewer that
        # stopped reading: they run on a thread of their own, given a moment, and never hold the run's end.
        stopper = threading.Thread(target=self._stop_server, name="foxglove-stop", daemon=True)
        stopper.start()
        stopper.join(STOP_WAIT_S)

    def _stop_server(self) -> None:
        self._thread.join()
        for channel in self.channels.values():
            channel.close()
        self.server.stop()
