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

    As the source's `Delivery` says: every frame queued in order, or (the newest frame) a queue of one, where a frame
    the runner has not taken when the next one arrives is dropped (counted), so the runner never works through a
    backlog."""

    def __init__(self, source: StereoSource, options, first_frame: int):
        """options: the run's RunOptions (max_frames, calibration, queue_size)."""
        super().__init__(daemon=True)
        self.source, self.first_frame = source, first_frame
        newest_only = source.delivery.newest_only
        self.max_frames = None if newest_only else options.max_frames  # the newest frame: the main loop counts stepped ones
        self.rectify = Rectifier(options.calibration) if options.calibration is not None else None
        self.frames: queue.Queue = queue.Queue(maxsize=1 if newest_only else options.queue_size)
        self._put = self._replace_newest if newest_only else self._hand_over
        self.error: BaseException | None = None
        self.stopping = threading.Event()
        self.dropped = 0

    def run(self) -> None:
        if not self.source.delivery.newest_only:  # the newest frame must be fresh: that reader keeps up at its own priority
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
                if not self._put(record):
                    return
        except BaseException as error:  # reported by the main thread
            self.error = error
        finally:
            if hasattr(frames, "close"):  # a generator: its source lets go of the file, bag or camera now
                frames.close()
            self._hand_over(END)

    def _replace_newest(self, item) -> bool:
        """This thread is the queue's only producer, so after taking out an untaken frame the put cannot block."""
        try:
            self.frames.get_nowait()
            self.dropped += 1
        except queue.Empty:
            pass
        self.frames.put_nowait(item)
        return True

    def _hand_over(self, item) -> bool:
        while not self.stopping.is_set():  # never blocks for ever on a consumer that has stopped
            try:
                self.frames.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False
