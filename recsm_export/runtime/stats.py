"""What a runner did on its stream: frames, keyframes and why, latency, the provider. Standard library + numpy."""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, field, fields

import numpy as np


@dataclass
class RunnerStats:
    """What the runner did. `STREAM_COUNTERS` are the fields a snapshot carries, so a restored stream counts on."""

    # last_photometric_error too: a resume that computes no frame (killed after the last one's resume point) reports it
    STREAM_COUNTERS = ("frames", "keyframes", "external_seeds", "keyframe_reasons", "keyframe_frames", "warnings",
                       "last_photometric_error")

    provider: str = ""
    precision: str = "fp32"
    fallback: str = ""  # why the runner does not run on the bundle's first choice ("" when it does)
    k: int = 0
    fit: str = "pad"  # how frames smaller than the bundle were placed (FrameGeometry)
    frames: int = 0
    keyframes: int = 0
    external_seeds: int = 0  # reset(initial_disparity=...) seeds that were used
    keyframe_reasons: Counter = field(default_factory=Counter)
    keyframe_frames: deque = field(default_factory=lambda: deque(maxlen=1000))  # (frame index, reason)
    latency_ms: deque = field(default_factory=lambda: deque(maxlen=1000))  # most recent frames
    total_ms: float = 0.0
    last_photometric_error: float = float("nan")
    warnings: list = field(default_factory=list)  # input that works but costs accuracy (grayscale frames), each said once

    @property
    def mean_latency_ms(self) -> float:
        return self.total_ms / self.frames if self.frames else float("nan")

    def to_dict(self) -> dict:
        recent = np.asarray(self.latency_ms) if self.latency_ms else np.asarray([np.nan])
        plain = {f.name: plain_value(getattr(self, f.name)) for f in fields(self) if f.name not in ("latency_ms", "total_ms")}
        return {**plain, "mean_latency_ms": self.mean_latency_ms, "median_latency_ms_recent": float(np.median(recent)),
                "p90_latency_ms_recent": float(np.percentile(recent, 90))}

    def counters(self) -> dict:
        """The stream's counts as JSON values (what `snapshot` keeps)."""
        return {name: plain_value(getattr(self, name)) for name in self.STREAM_COUNTERS}

    def load_counters(self, values: dict) -> None:
        self.frames, self.keyframes, self.external_seeds = values["frames"], values["keyframes"], values["external_seeds"]
        self.keyframe_reasons = Counter(values["keyframe_reasons"])
        self.keyframe_frames.clear()
        self.keyframe_frames.extend(tuple(item) for item in values["keyframe_frames"])
        self.warnings = list(values.get("warnings", []))
        error = values.get("last_photometric_error")  # older snapshots lack it; a NaN is stored as None by strict writers
        self.last_photometric_error = float(error) if isinstance(error, (int, float)) and not isinstance(error, bool) else float("nan")


def plain_value(value):
    """A stats value as JSON takes it (Counter -> dict, deque -> list)."""
    return dict(value) if isinstance(value, Counter) else list(value) if isinstance(value, (deque, list)) else value
