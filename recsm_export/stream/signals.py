"""Stopping a run cleanly on SIGINT / SIGTERM, and the exit codes a shell reports for them."""

from __future__ import annotations

import signal
import threading

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}  # 128 + the signal, as a shell reports it


class StopOnSignal:
    """SIGINT / SIGTERM while a run goes on: finish the frame (or stream) in flight, then stop (main thread only)."""

    def __init__(self):
        self.signal, self._previous = None, {}

    def _handle(self, number, frame) -> None:
        self.signal = number

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for number in EXIT_CODES:
                self._previous[number] = signal.signal(number, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for number, handler in self._previous.items():
            signal.signal(number, handler)
