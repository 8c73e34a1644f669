"""The accuracy a user gets from a candidate at the frames' own size: closed loop through the candidate's sessions
(the keyframe graph on frame 0, then the step graph on its own state), each frame placed into the graph as the
runner places it (`FrameGeometry`: scaled down to fit, padded) and the disparity and confidence taken back to the
frame's size, scored against the frame's ground truth."""

from __future__ import annotations

import numpy as np

from recsm.data.synthetic import StereoClip
from recsm_export.metrics import stereo as metrics
from recsm_export.runtime.frame_geometry import FrameGeometry
from recsm_export.export.precision.accuracy_gate import closed_loop_on_sessions


def closed_loop(keyframe, step, clip: StereoClip, graph_size: tuple[int, int], multiple: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(disparities [N, H, W], confidences [N, H, W] or None) at the clip's size, frames padded or scaled into the graph."""
    shown, confidences = closed_loop_on_sessions(keyframe, step, clip, FrameGeometry([1, 3, *graph_size], multiple, "pad"))
    return np.stack(shown), (None if confidences[0] is None else np.stack(confidences))


def clip_d1(predictions: np.ndarray, clip: StereoClip, first: int = 1) -> float:
    """Mean D1 (fraction) over frames first..N-1; frames 1.. for generated dev clips (frame 0 is the keyframe graph's,
    as recsm-compare scores them), 0.. for a real clip's protocol."""
    scores = [metrics.d1(predictions[t], clip.disparity[t], clip.valid[t]) for t in range(first, len(clip))]
    if np.isnan(scores).all():
        raise ValueError(f"clip {clip.seed} has no pixel with ground truth in frames {first}..{len(clip) - 1}")
    return float(np.nanmean(scores))
