"""The reader's and writer's threads yield the cores to inference: on a machine whose cores ONNX Runtime's thread pool
fills, a millisecond another thread takes from one core stalls the whole pool at its next barrier (the side work then
costs about twice its share of the cores, artifacts/stream-throughput.md). At the lowest priority the scheduler runs
decoding and encoding when a pool thread waits, and the bounded queues keep them from falling behind."""

from __future__ import annotations

import os
import threading

LOWEST_NICE = 19


def lower_this_threads_priority() -> None:
    """Linux: this thread's nice value to the lowest (a thread id is a PRIO_PROCESS target); elsewhere nothing."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), LOWEST_NICE)
    except (AttributeError, OSError):  # no setpriority (Windows), or not allowed: the run is only slower
        pass
