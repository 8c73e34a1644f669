"""The reader thread of recsm-run: decodes (and rectifies) a source's frames into a bounded queue, so decoding
overlaps inference on the main thread."""

from __future__ import annotations

import dataclasses
import queue
import threading

from recsm_export.camera.rectify import Rectifier

from . import side_threads
from .source import StereoSource

END = object()  # what the reader puts after the last frame


class FrameReader(threading.Thread):
    """Decodes (and rectifies) frames from `first_frame` on into a bounded queue; ends it with END.

    From a live source the queue holds one frame, the newest: a frame the runner has not taken when the next
    one arrives is dropped (counted), so the runner never works through a backlog."""

    def __init__(self, source: StereoSource, options, first_frame: int):
        """options: the run's RunOptions (max_frames, calibration, queue_size)."""
        super().__init__(daemon=True)
        self.source, self.first_frame = source, first_frame
        self.max_frames = None if source.live else options.max_frames  # live: the main loop counts stepped frames
        self.rectify = Rectifier(options.calibration) if options.calibration is not None else None
        self.frames: queue.Queue = queue.Queue(maxsize=1 if source.live else options.queue_size)
        self.error: BaseException | None = None
        self.stopping = threading.Event()
        self.dropped = 0

    def run(self) -> None:
        if not self.source.live:  # a camera's reader must keep up with the camera, so its newest frame is fresh
            side_threads.lower_this_threads_priority()
        frames = iter(self.source)
        try:
            for record in frames:
                if self.stopping.is_set():
                    break
                if self.max_frames is not None and record.index >= self.max_frames:
                    break
                if record.index < self.first_frame:  # decoded to reach the resume point, computed before
                    continue
                if self.rectify is not None:  # here, so that remapping overlaps inference
                    record = dataclasses.replace(record, **dict(zip(("left", "right"), self.rectify(record.left, record.right))))
                if self.source.live:
                    self._replace_newest(record)
                elif not self._hand_over(record):
                    return
        except BaseException as error:  # reported by the main thread
            self.error = error
        finally:
            if hasattr(frames, "close"):  # a generator: its source lets go of the file, bag or camera now
                frames.close()
            self._hand_over(END)

    def _replace_newest(self, item) -> None:
        """This thread is the queue's only producer, so after taking out an untaken frame the put cannot block."""
        try:
            self.frames.get_nowait()
            self.dropped += 1
        except queue.Empty:
            pass
        self.frames.put_nowait(item)

    def _hand_over(self, item) -> bool:
        while not self.stopping.is_set():  # never blocks for ever on a consumer that has stopped
            try:
                self.frames.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False
