"""The writer thread of recsm-run: each frame's outputs are written whole, then (every resume_every frames) the
resume point after them (resume.py says what it holds), so a resumed run's files are an uninterrupted run's."""

from __future__ import annotations

import queue
import threading
from pathlib import Path

from . import resume, side_threads
from .reader import END
from .sinks import Sink


class FrameWriter(threading.Thread):
    """Writes each frame's outputs, and the resume points the job hands it after them, from a bounded queue: a job is
    (FrameResult or None, resume state or None), END ends it."""

    def __init__(self, queue_size: int, outputs: list[Sink], out: Path):
        super().__init__(daemon=True)
        self.outputs, self.out = outputs, out
        self.jobs: queue.Queue = queue.Queue(maxsize=queue_size)
        self.error: BaseException | None = None

    def run(self) -> None:
        side_threads.lower_this_threads_priority()
        try:
            while True:
                job = self.jobs.get()
                if job is END:
                    break
                frame, snapshot = job  # either may be None: a frame without a resume point, a resume point alone
                if frame is not None:
                    for output in self.outputs:
                        output.write(frame)
                if snapshot is not None:  # only once every file of the frames before it is complete
                    resume.save(self.out, snapshot)
        except BaseException as error:  # reported by the main thread
            self.error = error
            while self.jobs.get() is not END:  # keep draining so the producer never blocks
                pass
        finally:
            for output in self.outputs:
                try:
                    output.close()
                except BaseException as error:
                    self.error = self.error or error
