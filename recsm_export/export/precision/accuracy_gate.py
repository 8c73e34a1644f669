"""The accuracy gate: a precision variant stays in a bundle only if its closed-loop D1 against
ground truth is within ACCURACY_MARGIN_POINTS of the fp32 graphs' on the same frames, and, where the
graphs output a confidence, its ranking of the pixels (AUSE, runtime/sparsification.py) is within
CONFIDENCE_MARGIN_AUSE of fp32's: a confidence that no longer says which pixels are wrong costs a user as
much as a worse disparity.

Numerical validation (validate.py) says how far a variant is from torch; this says whether that
distance costs a user anything. Both clip sets are run as a deployment runs them: the keyframe
graph on frame 0, then the step graph fed its own state, frames placed into the graph's fixed
size as the runner places them (FrameGeometry, padded).

- synthetic: the reserved evaluation seeds, generated at the bundle's size; D1 over frames 1..N-1
  (frame 0 is the keyframe graph's, the same in every variant), as recsm-eval reports them.
- aloe: the real Aloe clip built by its protocol (../shared/data/aloe/README.md), where its files
  are installed (opencv-doc); D1 over all 30 frames, holes as errors, as the protocol says. Absent,
  the gate says so and judges on the synthetic set alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from recsm.data.aloe import aloe_clip, find_aloe
from recsm.data.synthetic import EVAL_SEEDS, StereoClip, generate_clip
from recsm_export.metrics import stereo as metrics
from recsm_export.runtime.sessions import GraphOutputs
from recsm_export.runtime.runner import FrameGeometry
from recsm_export.metrics.sparsification import sparsification

from .table import ACCURACY_MARGIN_POINTS, CONFIDENCE_MARGIN_AUSE

GATE_SEEDS = EVAL_SEEDS[:4]


@dataclass
class GateClips:
    synthetic: list[StereoClip]
    aloe: StereoClip | None
    notes: list[str] = field(default_factory=list)  # e.g. why Aloe is not part of the gate


def gate_clips(height: int, width: int, frames: int, aloe_folder=None) -> GateClips:
    """The clips every variant of one bundle is judged on (made once per export)."""
    synthetic = [generate_clip(seed, height, width, frames) for seed in GATE_SEEDS]
    try:
        return GateClips(synthetic, aloe_clip(find_aloe(aloe_folder)))
    except (FileNotFoundError, ValueError) as error:
        return GateClips(synthetic, None, [f"Aloe clip not in the gate: {error}"])


@dataclass
class AccuracyFigures:
    synthetic_d1: float  # mean D1 over the synthetic clips' frames 1..N-1, fraction
    aloe_d1: float | None  # mean D1 over the Aloe clip's frames, fraction; None without it
    # AUSE of the confidence over the same pixels, pooled; None where the graphs have no confidence (or no Aloe).
    synthetic_ause: float | None = None
    aloe_ause: float | None = None

    def to_dict(self) -> dict:
        def rounded(value, scale=1.0, digits=5):
            return None if value is None else round(scale * value, digits)
        return {"synthetic_d1_percent": rounded(self.synthetic_d1, 100, 3), "aloe_d1_percent": rounded(self.aloe_d1, 100, 3),
                "synthetic_confidence_ause": rounded(self.synthetic_ause), "aloe_confidence_ause": rounded(self.aloe_ause)}


def closed_loop_on_sessions(keyframe, step, clip: StereoClip, geometry: FrameGeometry) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
    """(predictions as shown, confidences or None) at the clip's size: keyframe session on frame 0, then the step
    session on its own state."""
    h, w = clip.left.shape[1:3]
    placement = geometry.place(h, w)
    key_inputs = [i.name for i in keyframe.get_inputs()]
    step_inputs = [i.name for i in step.get_inputs()]
    key_outputs = [o.name for o in keyframe.get_outputs()]
    step_outputs = [o.name for o in step.get_outputs()]
    predictions, confidences, state = [], [], None
    for left, right in zip(clip.left, clip.right):
        l, r = geometry.image_to_graph(left, placement), geometry.image_to_graph(right, placement)
        if state is None:
            out = GraphOutputs.of(key_outputs, keyframe.run(None, dict(zip(key_inputs, (l, r)))))
        else:
            out = GraphOutputs.of(step_outputs, step.run(None, dict(zip(step_inputs, (l, r, state)))))
        state = out.state
        predictions.append(geometry.disparity_from_graph(out.shown, placement, h, w))
        confidences.append(None if out.confidence is None else geometry.confidence_from_graph(out.confidence, placement, h, w))
    return predictions, confidences


def _ause(predictions, confidences, clips: list[StereoClip], first: int) -> float | None:
    if any(c is None for c in confidences):
        return None
    gt = np.concatenate([clip.disparity[first:].ravel() for clip in clips])
    valid = np.concatenate([clip.valid[first:].ravel() for clip in clips]) & (gt > 0)
    return sparsification(np.concatenate([c.ravel() for c in confidences]), np.concatenate([p.ravel() for p in predictions]),
                          gt, valid).ause


def measure(keyframe, step, clips: GateClips, graph_height: int, graph_width: int, multiple: int) -> AccuracyFigures:
    """Closed-loop D1 (and the confidence's AUSE) of one (keyframe session, step session) pair on the gate's clips."""
    geometry = FrameGeometry([1, 3, graph_height, graph_width], multiple, "pad")
    scores, shown, confident = [], [], []
    for clip in clips.synthetic:
        predictions, confidences = closed_loop_on_sessions(keyframe, step, clip, geometry)
        scores += [metrics.d1(p, clip.disparity[t], clip.valid[t]) for t, p in enumerate(predictions) if t > 0]
        shown += predictions[1:]
        confident += confidences[1:]
    figures = AccuracyFigures(float(np.mean(scores)), None, _ause(shown, confident, clips.synthetic, 1))
    if clips.aloe is not None:
        predictions, confidences = closed_loop_on_sessions(keyframe, step, clips.aloe, geometry)
        figures.aloe_d1 = float(np.mean([metrics.d1(p, clips.aloe.disparity[t], clips.aloe.valid[t]) for t, p in enumerate(predictions)]))
        figures.aloe_ause = _ause(predictions, confidences, [clips.aloe], 0)
    return figures


def verdict(variant: AccuracyFigures, fp32: AccuracyFigures, margin_points: float = ACCURACY_MARGIN_POINTS,
            margin_ause: float = CONFIDENCE_MARGIN_AUSE) -> str:
    """"" when the variant passes, else the figures that refuse it."""
    failures = []
    pairs = [("synthetic", variant.synthetic_d1, fp32.synthetic_d1), ("Aloe", variant.aloe_d1, fp32.aloe_d1)]
    for name, mine, reference in pairs:
        if mine is None or reference is None:
            continue
        if not np.isfinite(mine) or 100 * (mine - reference) > margin_points:
            failures.append(f"{name} closed-loop D1 {100 * mine:.2f} % against fp32's {100 * reference:.2f} % "
                            f"(+{100 * (mine - reference):.2f} points, limit +{margin_points:g})")
    for name, mine, reference in (("synthetic", variant.synthetic_ause, fp32.synthetic_ause), ("Aloe", variant.aloe_ause, fp32.aloe_ause)):
        if mine is None or reference is None:
            continue
        if not np.isfinite(mine) or mine - reference > margin_ause:
            failures.append(f"{name} confidence AUSE {mine:.4f} against fp32's {reference:.4f} "
                            f"(+{mine - reference:.4f}, limit +{margin_ause:g}): it ranks the pixels worse")
    return "; ".join(failures)
