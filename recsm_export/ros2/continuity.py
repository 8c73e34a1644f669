"""When a live stream is a new stream: the recurrent state (the previous disparity) belongs to the scene it came
from, so the node resets the runner when the pair it is about to step does not continue the one stepped before:

- the stamps jumped: a pair whose stamp is before the previous pair's (a bag played again, a camera restarted) or
  further after it than `max_stamp_gap` seconds (a camera that stalled);
- its frames have another size (a camera that changed resolution);
- its rig changed (a new camera info: recalibrated, or another camera on the same topics).

The stamps are compared over every pair the subscriptions form, stepped or not (`StampContinuity`, on the
executor's thread): while a frame is in inference the pairs between are dropped (newest-pair policy), and a node that
steps slower than one frame per `max_stamp_gap` must still see one stream where the camera sends one. Each jump starts
a new stream, numbered, and every record carries its stream's number (`FrameRecord.stream`): the loop resets once
when the number changes, however many pairs were dropped in between, and says why. Size and rig are properties of
the pair itself, compared between the pairs stepped (`StreamContinuity`).
"""

from __future__ import annotations

import threading
from collections import deque

KEPT_REASONS = 16  # the reasons of the last jumps; a loop that fell further behind names these


def rig_key(calibration) -> tuple | None:
    if calibration is None:
        return None
    return (round(calibration.fx, 9), round(calibration.baseline, 12), tuple(calibration.q.ravel().round(9)))


class StampContinuity:
    """The stream number of each pair formed, in the order they are formed."""

    def __init__(self, max_gap_s: float):
        self.max_gap_s = max_gap_s  # live: the node sets it (0: gaps never start a stream)
        self.stream = 0
        self._stamp: int | None = None
        self._reasons: deque = deque(maxlen=KEPT_REASONS)  # (stream, why it started)
        self._lock = threading.Lock()

    def arrived(self, stamp_ns: int) -> int:
        """The number of the stream the pair stamped `stamp_ns` belongs to."""
        with self._lock:
            reason, last = None, self._stamp
            if last is not None and stamp_ns < last:
                reason = f"the stamps went back in time by {(last - stamp_ns) / 1e9:.3f} s"
            elif last is not None and self.max_gap_s > 0 and stamp_ns - last > self.max_gap_s * 1e9:
                reason = f"{(stamp_ns - last) / 1e9:.3f} s between two stamps (max_stamp_gap {self.max_gap_s:g} s)"
            self._stamp = stamp_ns
            if reason is not None:
                self.stream += 1
                self._reasons.append((self.stream, reason))
            return self.stream

    def reasons(self, after: int, upto: int) -> list[str]:
        """Why streams after+1 .. upto started (those still kept)."""
        with self._lock:
            return [reason for stream, reason in self._reasons if after < stream <= upto]


class StreamContinuity:
    """Whether each pair stepped continues the one stepped before it."""

    def __init__(self):
        self._stream, self._size, self._rig, self._first = 0, None, None, True

    def check(self, record, stamps: StampContinuity | None = None) -> str | None:
        """Why `record` starts a new stream (the reset's reason to log), or None when it continues the last one."""
        size, rig = tuple(record.left.shape[:2]), rig_key(record.calibration)
        reason = None
        if not self._first:
            if record.stream != self._stream:
                jumps = stamps.reasons(self._stream, record.stream) if stamps is not None else []
                reason = "; ".join(jumps[-3:]) or "the stamps jumped"
                if len(jumps) > 1:
                    reason += f" ({len(jumps)} jumps since the last frame stepped)"
            elif size != self._size:
                reason = f"the frames changed size from {self._size[1]}x{self._size[0]} to {size[1]}x{size[0]}"
            elif rig != self._rig:
                reason = "the camera info changed" if rig is not None and self._rig is not None else (
                    "the camera info arrived" if rig is not None else "the camera info is gone")
        self._stream, self._size, self._rig, self._first = record.stream, size, rig, False
        return reason
