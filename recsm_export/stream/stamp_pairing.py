"""Left and right images paired by header stamp: exactly, or within a tolerance (`slop`).

Written once for a bag (ros_bag.py, messages in stamp order) and a live ROS 2 graph (ros2/subscription.py, messages
as they arrive): each side's messages wait in arrival order; when both sides have one waiting, the two oldest pair
if their stamps are within the tolerance, otherwise the older one can no longer find a partner (stamps only grow on a
topic) and is dropped, counted as unpaired. A message with the stamp of the one before it on its side (recorded or
sent twice) is one frame, not two: stepped once, counted as a duplicate. Live, a side whose partner never comes
(a dead right camera) keeps at most `max_waiting` messages: the oldest beyond that are dropped and counted too. A
stamp earlier than the one before it on its side (a bag played again) starts over: what waited is dropped, counted.

Only the stamps are read here: the payloads are whatever the caller pairs (bag messages, rclpy messages).
"""

from __future__ import annotations

from collections import deque
from typing import Any, Iterator

LEFT, RIGHT = 0, 1


class StampPairer:
    def __init__(self, tolerance_ns: int, max_waiting: int | None = None):
        if tolerance_ns < 0:
            raise ValueError(f"the stamp tolerance must be >= 0, got {tolerance_ns} ns")
        if max_waiting is not None and max_waiting < 1:
            raise ValueError(f"max_waiting must be >= 1, got {max_waiting}")
        self.tolerance_ns, self.max_waiting = int(tolerance_ns), max_waiting
        self.waiting: tuple[deque, deque] = (deque(), deque())
        self.unpaired, self.duplicates = [0, 0], [0, 0]
        self._last: list[int | None] = [None, None]
        self.restarts = 0  # times a side's stamp went back in time

    def add(self, side: int, stamp_ns: int, item: Any) -> Iterator[tuple[Any, Any]]:
        """Offer one side's message; yields the (left item, right item) pairs it completes, oldest first."""
        if stamp_ns == self._last[side]:
            self.duplicates[side] += 1
            return
        if self._last[side] is not None and stamp_ns < self._last[side]:  # back in time: a new stream
            self.restart()
            self.restarts += 1
        self._last[side] = stamp_ns
        waiting = self.waiting[side]
        waiting.append((stamp_ns, item))
        if self.max_waiting is not None and len(waiting) > self.max_waiting:
            waiting.popleft()
            self.unpaired[side] += 1
        lefts, rights = self.waiting
        while lefts and rights:
            (left_ns, left), (right_ns, right) = lefts[0], rights[0]
            if abs(left_ns - right_ns) <= self.tolerance_ns:
                lefts.popleft()
                rights.popleft()
                yield left, right
            else:
                older = LEFT if left_ns < right_ns else RIGHT
                self.waiting[older].popleft()
                self.unpaired[older] += 1

    def restart(self) -> None:
        """A stream that jumped back in time (a bag played again): what waits is dropped (counted), stamps start over."""
        for side in (LEFT, RIGHT):
            self.unpaired[side] += len(self.waiting[side])
            self.waiting[side].clear()
        self._last = [None, None]

    def finish(self) -> None:
        """The end of the stream: whatever still waits had no partner."""
        for side in (LEFT, RIGHT):
            self.unpaired[side] += len(self.waiting[side])
            self.waiting[side].clear()
