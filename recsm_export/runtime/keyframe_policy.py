"""When the next frame goes through the keyframe graph instead of the step graph.

Lost-track check: the photometric error of the right image warped onto the left by the new disparity as shown
(photometric.py) is compared with a running baseline of the same error since the last keyframe; a frame whose
error exceeds `ratio` x baseline (default 2.0) and `floor` levels (default 6.0, so clean textureless scenes do
not trigger on noise) is re-run through the keyframe graph. A scene cut leaves the step graph searching around
a disparity that belongs to another scene; the warped image then stops matching and the error typically jumps
several-fold.

Where the graphs output a confidence (schema 3), a frame whose mean confidence falls below its running mean since
the keyframe divided by `confidence_drop` is lost track too. The drop is derived for each kind of confidence on
generated dev clips, by one rule (docs/experiments.md, lost-track-signal and confidence-drop): 24 clips cut from one
dev clip to another, 24 uncut, the threshold with as many false triggers on the uncut frames as the error rule. For
the learned head 1.065 (its error rule found 5 of 24 cuts, the confidence 23 at the same 4 false triggers in 336
uncut frames, and a re-seed at a cut lowered D1 over the next 8 frames from 41 to 27 %); for the analytic map with
the shipped constants 1.009 (the error rule 4 cuts at 17 false triggers, the confidence drop 17 cuts at 17; AUC 0.84
against 0.50). A bundle's
model config records the analytic map's (`analytic.lost_track_drop`); others take the head's.
"""

from __future__ import annotations

import numpy as np


# The learned head's: running mean / mean on uncut dev frames, 1.066 at their 99th percentile, 1.064 where the drop
# has as many false triggers as the error rule (lost-track-signal).
CONFIDENCE_DROP = 1.065


def confidence_drop_for(model: dict) -> float:
    """The drop derived for a bundle's confidence (its manifest's model table): the analytic map's records its own,
    the learned head's (and a bundle's from before the analytic map) is CONFIDENCE_DROP."""
    config = model.get("config", {}) if isinstance(model, dict) else {}
    drop = config.get("analytic", {}).get("lost_track_drop") if config.get("confidence_map") == "analytic" else None
    return float(drop) if isinstance(drop, (int, float)) and drop >= 1 else CONFIDENCE_DROP


class KeyframePolicy:
    """When the next frame goes through the keyframe graph instead of the step: the first frame,
    after a reset, a change of frame size, every `every` frames if set, a non-finite output, and
    when the photometric error or the mean confidence says the recursion lost track (see the module docstring)."""

    FIELDS = ("pending_reason", "frame_size", "since_keyframe", "baseline_error", "restart_had_evidence", "baseline_confidence")

    def __init__(self, every: int | None, ratio: float, floor: float, confidence_drop: float = CONFIDENCE_DROP):
        if every is not None and every < 1:
            raise ValueError(f"keyframe_every must be >= 1, got {every}")
        self.every, self.ratio, self.floor, self.confidence_drop = every, ratio, floor, confidence_drop
        self.start("first frame")

    def start(self, reason: str) -> None:
        """Forget the stream: the next frame is a keyframe for `reason`."""
        self.pending_reason, self.frame_size, self.since_keyframe, self.baseline_error = reason, None, 0, None
        self.restart_had_evidence, self.baseline_confidence = True, None

    def reset(self) -> None:
        """The user reset the runner: the next frame is a keyframe, the baseline starts afresh."""
        self.pending_reason, self.baseline_error, self.baseline_confidence = "reset", None, None

    def reason_for(self, size: tuple[int, int]) -> str | None:
        if self.pending_reason:
            return self.pending_reason
        if self.frame_size != size:
            return "frame size changed"
        if self.every and self.since_keyframe >= self.every:
            return f"every {self.every} frames"
        return None

    def lost_track(self, error: float, confidence: float | None = None) -> bool:
        """`confidence`: the step's mean confidence over the frame, None where the graphs have none."""
        # No evidence: the disparity sends (almost) every match outside the image. Lost, unless the keyframe before
        # had none either (an untrained model, a blank scene): a re-seed would not do better.
        if not np.isfinite(error):
            return self.restart_had_evidence
        if confidence is not None and self.baseline_confidence is not None and confidence * self.confidence_drop < self.baseline_confidence:
            return True
        if self.baseline_error is None:
            return False
        return error > self.floor and error > self.ratio * self.baseline_error

    def stepped(self, error: float, confidence: float | None = None) -> None:
        """A step was kept: its error (and mean confidence) join the running baselines."""
        self.baseline_error = error if self.baseline_error is None else 0.9 * self.baseline_error + 0.1 * error
        if confidence is not None:
            self.baseline_confidence = (confidence if self.baseline_confidence is None
                                        else 0.9 * self.baseline_confidence + 0.1 * confidence)

    def restarted(self, error: float | None, confidence: float | None = None) -> None:
        """A keyframe (or a user's seed, error None) starts the count and the baselines afresh; a keyframe without
        evidence (error not finite) leaves no baseline, so the next step's own error starts it."""
        self.since_keyframe = 0
        self.baseline_error = error if error is not None and np.isfinite(error) else None
        self.baseline_confidence = confidence
        self.restart_had_evidence = error is None or bool(np.isfinite(error))  # a user's seed: a keyframe may do better

    def done(self, size: tuple[int, int]) -> None:
        self.frame_size, self.since_keyframe, self.pending_reason = size, self.since_keyframe + 1, None

    def to_dict(self) -> dict:
        return {name: getattr(self, name) for name in self.FIELDS}

    def load(self, values: dict) -> None:
        for name in self.FIELDS:
            older = {"restart_had_evidence": True, "baseline_confidence": None}  # what older snapshots lack
            setattr(self, name, values.get(name, older[name]) if name in older else values[name])
        self.frame_size = tuple(self.frame_size) if self.frame_size else None
