"""When a live stream is a new stream: the recurrent state (the previous disparity) belongs to the scene it came
from, so the node resets the runner when the pair it is about to step does not continue the one stepped before:

- its stamp is before the previous one (a bag played again, a camera restarted) or further after it than
  `max_stamp_gap` seconds (a camera that stalled);
- its frames have another size (a camera that changed resolution);
- its rig changed (a new camera info: recalibrated, or another camera on the same topics).

The frames dropped in between (newest-pair policy) do not count: only the pairs stepped are compared.
"""

from __future__ import annotations


def rig_key(calibration) -> tuple | None:
    if calibration is None:
        return None
    return (round(calibration.fx, 9), round(calibration.baseline, 12), tuple(calibration.q.ravel().round(9)))


class StreamContinuity:
    def __init__(self):
        self._stamp, self._size, self._rig, self._first = None, None, None, True

    def check(self, record, max_gap_s: float) -> str | None:
        """Why `record` starts a new stream (the reset's reason to log), or None when it continues the last one."""
        stamp = record.stamp.bag_time if record.stamp is not None else None
        size, rig = tuple(record.left.shape[:2]), rig_key(record.calibration)
        reason = None
        if not self._first:
            if stamp is not None and self._stamp is not None and stamp < self._stamp:
                reason = f"the stamps went back in time by {(self._stamp - stamp) / 1e9:.3f} s"
            elif stamp is not None and self._stamp is not None and max_gap_s > 0 and stamp - self._stamp > max_gap_s * 1e9:
                reason = f"{(stamp - self._stamp) / 1e9:.3f} s between two stamps (max_stamp_gap {max_gap_s:g} s)"
            elif size != self._size:
                reason = f"the frames changed size from {self._size[1]}x{self._size[0]} to {size[1]}x{size[0]}"
            elif rig != self._rig:
                reason = "the camera info changed" if rig is not None and self._rig is not None else (
                    "the camera info arrived" if rig is not None else "the camera info is gone")
        self._stamp, self._size, self._rig, self._first = stamp, size, rig, False
        return reason
