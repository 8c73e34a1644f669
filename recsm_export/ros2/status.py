"""What the node has done, as one log line every N frames stepped: latency from the left image's stamp to the
publish (the ROS clock) and from the pair's arrival to the publish, frames in (pairs formed), out (published),
dropped (pairs a newer one replaced while a frame was in inference) and unmatched (images without a partner), and
the keyframes. The latency percentiles are over the last WINDOW frames, so memory stays flat."""

from __future__ import annotations

import time
from collections import deque

import numpy as np

WINDOW = 1000


class NodeStatus:
    def __init__(self):
        self.out = 0
        self.stamp_latency_ms: deque = deque(maxlen=WINDOW)
        self.arrival_latency_ms: deque = deque(maxlen=WINDOW)
        self.first = self.last = None  # perf_counter of the first and the last publish: the rate is between them

    def published(self, record, now_ns: int) -> None:
        self.out += 1
        self.last = time.perf_counter()
        if self.first is None:
            self.first = self.last
        if record.stamp is not None:
            self.stamp_latency_ms.append((now_ns - record.stamp.bag_time) / 1e6)
        if record.captured is not None:
            self.arrival_latency_ms.append((time.perf_counter() - record.captured) * 1e3)

    def summary(self, counts: dict, dropped: int, keyframes: int) -> dict:
        def percentiles(values):
            return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99))} if values else None

        seconds = self.last - self.first if self.first is not None else 0.0  # not the idle time after the last frame
        pairs_in = self.out + dropped + counts["replaced"] + counts["undecodable"]
        return {"frames_in": pairs_in, "frames_out": self.out, "dropped": dropped + counts["replaced"],
                "unmatched": counts["unpaired"], "undecodable": counts["undecodable"], "images": counts["received"],
                "keyframes": keyframes, "fps": (self.out - 1) / seconds if seconds > 0 else 0.0,
                "latency_ms": percentiles(list(self.stamp_latency_ms)),
                "arrival_latency_ms": percentiles(list(self.arrival_latency_ms))}

    @staticmethod
    def line(s: dict) -> str:
        def ms(p):
            return f"p50 {p['p50']:.1f} / p99 {p['p99']:.1f} ms" if p else "n/a"

        return (f"status: {s['frames_in']} pairs in, {s['frames_out']} out, {s['dropped']} dropped, unmatched left/right "
                f"{s['unmatched'][0]}/{s['unmatched'][1]}, {s['keyframes']} keyframe(s), {s['fps']:.1f} fps; latency stamp to "
                f"publish {ms(s['latency_ms'])}, arrival to publish {ms(s['arrival_latency_ms'])}")
