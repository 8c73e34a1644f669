"""Stage 3: prove numerically that each ONNX graph computes what the torch model computes.

Inputs are generated stereo frames (a scene with exact disparity), not only noise. Step graphs are
compared open loop (the same context to both sides: the previous frame's ground truth) and closed
loop: each side feeds its own previous state back for N frames, as a deployment does, so errors
that compound through the recursion show. A graph with a state output beside the shown disparity has
each output compared open loop on its own bounds, and what it shows closed loop.

Open loop, every pixel of every frame must be within atol. Closed loop the bounds are on the
error's distribution, and they widen to what the model itself does with an error of the export's
size: a recursion amplifies float rounding at a few unstable pixels (where a soft-argmin is split
between two candidates) frame after frame, so torch against torch differs from a seed perturbed by
rounding-sized noise about as much as a correct ONNX graph does (measurements in
docs/design.md). So each closed-loop frame must have its 99th percentile
within atol, its 99.9th within CLOSED_LOOP_TAIL_FACTOR x atol and every pixel within
CLOSED_LOOP_MAX_FACTOR x atol, or within SENSITIVITY_FACTOR x the same statistic of a reference:
torch's closed loop from the shared seed perturbed by uniform noise as large as this graph's worst
open-loop error (at most REFERENCE_NOISE_CAP x atol), against torch's unperturbed one. An export error that compounds (a bias, a
drifting region) fails the early frames, where the reference is still small; a NaN fails every bound.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from recsm import RecSM
from recsm.data.synthetic import StereoClip, generate_clip
from recsm_export.errors import ExportError
from recsm_export.runtime.providers import SessionSettings
from recsm_export.runtime.sessions import create_session
from recsm_export.runtime.sessions import GraphOutputs

from .graphs import GraphSpec

VALIDATION_SEED = 424_242  # a generated scene used only for numerical validation
CLOSED_LOOP_TAIL_FACTOR = 10.0  # bound on the 99.9th percentile, x atol
CLOSED_LOOP_MAX_FACTOR = 40.0  # bound on every pixel, x atol
SENSITIVITY_SEED = 7  # the reference perturbation's noise is drawn from this seed: validation is repeatable
# The export adds a fresh error at every step where the reference is perturbed once, and which pixels a
# chaotic recursion blows up changes with the noise: the closed-loop bounds allow 3x the reference's statistics.
SENSITIVITY_FACTOR = 3.0
REFERENCE_NOISE_CAP = 0.02  # x atol: the reference's perturbation is at most 1e-3 px at the default atol
# A reduced-precision variant (precision/table.py) is bounded on the error's distribution only, open loop
# too: p99 within its own bound, p99.9 within this factor of it, every pixel finite. Closed loop the
# bounds widen as for fp32, with the reference seed perturbed by the variant's median open-loop p99.
# Whether the variant costs accuracy is the accuracy gate's question (precision/accuracy_gate.py).
REDUCED_TAIL_FACTOR = 4.0
UNBOUNDED = float(np.finfo(np.float32).max)  # a bound only a non-finite error exceeds
# The confidence is a probability computed from the disparity's own tensors: open loop every pixel within
# CONFIDENCE_ATOL of torch's. Closed loop the two sides' disparities drift apart by the bounds above, and where
# a shown disparity moves, its confidence moves with it: p99 within CONFIDENCE_ATOL, p99.9 within
# CONFIDENCE_TAIL, every pixel finite, or, as for the disparity, SENSITIVITY_FACTOR x what torch's own confidence
# does from the perturbed seed. A reduced precision's confidence must only be finite: bf16 moves it by tenths at
# some pixels (the full-resolution logit sums several cues), and whether it still ranks pixels as well as fp32's
# is the accuracy gate's question (its AUSE against fp32's).
CONFIDENCE_ATOL = 0.01
CONFIDENCE_TAIL = 0.05


class ValidationError(ExportError):
    """ONNX and torch disagree beyond tolerance; the message names graph, frame and error."""


@dataclass
class OutputComparison:
    """Like Polygraphy's OutputCompareResult: the figures and the tolerance that would have passed."""

    max_abs: float
    mean_abs: float
    p99_abs: float
    p999_abs: float
    max_rel: float  # |onnx - torch| / max(|torch|, 1 px)
    smallest_passing_atol: float  # the atol at which this comparison, with the same factors and reference, would pass
    atol: float  # the tolerance asked for; every limit is at least this
    p99_limit: float  # bound on the 99th percentile: atol, or the reference's if larger
    tail_limit: float  # bound on the 99.9th percentile
    max_limit: float
    passed: bool

    @classmethod
    def of(cls, onnx_out: np.ndarray, torch_out: np.ndarray, atol: float, tail_limit: float | None = None,
           max_limit: float | None = None, reference: "OutputComparison | None" = None) -> "OutputComparison":
        """reference: the model's own divergence at this frame (closed loop); each bound is at least
        SENSITIVITY_FACTOR x its statistic."""
        tail_limit = atol if tail_limit is None else tail_limit
        max_limit = atol if max_limit is None else max_limit
        p99_limit = atol
        if reference is not None:
            p99_limit = max(atol, SENSITIVITY_FACTOR * reference.p99_abs)
            tail_limit = max(tail_limit, SENSITIVITY_FACTOR * reference.p999_abs)
            max_limit = max(max_limit, SENSITIVITY_FACTOR * reference.max_abs)
        if onnx_out.shape != torch_out.shape:
            raise ValidationError(f"output shape {onnx_out.shape} differs from torch's {torch_out.shape}")
        diff = np.abs(onnx_out.astype(np.float64) - torch_out.astype(np.float64))
        if not np.all(np.isfinite(diff)):
            diff = np.where(np.isfinite(diff), diff, np.inf)
        max_abs, p99, p999 = float(diff.max()), float(np.percentile(diff, 99)), float(np.percentile(diff, 99.9))
        smallest = max(p99 * atol / p99_limit, p999 * atol / tail_limit, max_abs * atol / max_limit)
        passed = p99 <= p99_limit and p999 <= tail_limit and max_abs <= max_limit
        return cls(max_abs, float(diff.mean()), p99, p999, float((diff / np.maximum(np.abs(torch_out), 1.0)).max()),
                   smallest, atol, p99_limit, tail_limit, max_limit, passed)


@dataclass
class GraphValidation:
    file: str
    height: int
    width: int
    provider: str = "CPUExecutionProvider"
    precision: str = "fp32"
    open_loop: list[OutputComparison] = field(default_factory=list)  # the disparity shown
    closed_loop: list[OutputComparison] = field(default_factory=list)
    open_loop_state: list[OutputComparison] = field(default_factory=list)  # the state output, where the graph has one
    # The confidence output, where the graph has one: a probability, so its bounds are CONFIDENCE_* (not px).
    open_loop_confidence: list[OutputComparison] = field(default_factory=list)
    closed_loop_confidence: list[OutputComparison] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.open_loop + self.open_loop_state + self.closed_loop + self.open_loop_confidence
                   + self.closed_loop_confidence)

    @property
    def worst_max_abs(self) -> float:
        """The worst disparity error (px); the confidence's is reported apart."""
        return max(c.max_abs for c in self.open_loop + self.open_loop_state + self.closed_loop)

    def first_failure(self) -> str | None:
        for mode, rows, unit in (("open loop", self.open_loop, "px"), ("open loop (state output)", self.open_loop_state, "px"),
                                 ("closed loop", self.closed_loop, "px"), ("open loop (confidence)", self.open_loop_confidence, ""),
                                 ("closed loop (confidence)", self.closed_loop_confidence, "")):
            for frame, c in enumerate(rows):
                if not c.passed:
                    max_limit = "finite" if c.max_limit >= UNBOUNDED else f"{c.max_limit:.3g}"
                    return (f"{self.file} at {self.height}x{self.width} on {self.provider} ({self.precision}): {mode} frame {frame}: max abs error "
                            f"{c.max_abs:.3g} {unit} (limit {max_limit}), p99.9 {c.p999_abs:.3g} (limit {c.tail_limit:.3g}), "
                            f"p99 {c.p99_abs:.3g} (limit {c.p99_limit:.3g}), mean {c.mean_abs:.3g}").replace("  ", " ")
        return None

    def to_dict(self) -> dict:
        return {"file": self.file, "height": self.height, "width": self.width, "provider": self.provider,
                "precision": self.precision, "passed": self.passed,
                "worst_max_abs": self.worst_max_abs,
                "open_loop": [asdict(c) for c in self.open_loop], "open_loop_state": [asdict(c) for c in self.open_loop_state],
                "closed_loop": [asdict(c) for c in self.closed_loop],
                "open_loop_confidence": [asdict(c) for c in self.open_loop_confidence],
                "closed_loop_confidence": [asdict(c) for c in self.closed_loop_confidence]}


def validation_clip(height: int, width: int, frames: int) -> StereoClip:
    return generate_clip(VALIDATION_SEED, height, width, frames)


def _image(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(array.transpose(2, 0, 1)[None].astype(np.float32))


@torch.no_grad()
def validate_graph(model: RecSM, spec: GraphSpec, path: Path, clip: StereoClip, atol: float,
                   settings: SessionSettings = SessionSettings(), precision: str = "", reduced_p99: float | None = None) -> GraphValidation:
    """Keyframe graph: open loop on every frame. Step graph: open loop, then closed loop over the clip.
    The graph runs in a session made with `settings` (the CPU provider by default). `precision` names
    the variant for the report (default: the settings' compute precision); with `reduced_p99` (px) the
    bounds are a reduced precision's instead of atol's."""
    model.eval()
    spec = spec.for_model(model)  # the outputs are the model's, whatever the caller's spec says
    session = create_session(path, settings)
    n, h, w = clip.disparity.shape
    result = GraphValidation(path.name, h, w, settings.provider, precision or settings.precision)
    reduced = reduced_p99 is not None
    tolerance = reduced_p99 if reduced else atol
    # (p99.9, max) bounds open and closed loop; the p99 bound is `tolerance` in both.
    open_limits = (REDUCED_TAIL_FACTOR * tolerance, UNBOUNDED) if reduced else (atol, atol)
    closed_limits = (REDUCED_TAIL_FACTOR * tolerance, UNBOUNDED) if reduced else (CLOSED_LOOP_TAIL_FACTOR * atol, CLOSED_LOOP_MAX_FACTOR * atol)
    lefts = [_image(f) for f in clip.left]
    rights = [_image(f) for f in clip.right]

    def torch_run(left, right, prev: np.ndarray | None):
        """The keyframe path (prev None) runs every SCS, as the keyframe graph does; a step runs the graph's K."""
        if prev is None:
            result = model.step(torch.from_numpy(left), torch.from_numpy(right), None)
        else:
            result = model.step(torch.from_numpy(left), torch.from_numpy(right), torch.from_numpy(prev), k=spec.k)
        confidence = None if result.confidence is None else result.confidence.numpy()
        return GraphOutputs(result.shown.numpy(), result.state.numpy(), confidence)

    output_names = [o.name for o in session.get_outputs()]

    def onnx_run(left, right, prev: np.ndarray | None):
        feeds = {"left": left, "right": right} if prev is None else {"left": left, "right": right, "prev_disp": prev}
        return GraphOutputs.of(output_names, session.run(None, feeds))

    if reduced:  # a probability differs by at most 1: only a non-finite value fails
        confidence_open = confidence_closed = (1.0, 1.0, UNBOUNDED)
    else:
        confidence_open, confidence_closed = (CONFIDENCE_ATOL,) * 3, (CONFIDENCE_ATOL, CONFIDENCE_TAIL, UNBOUNDED)

    def compare_confidence(onnx, torch_side, rows: list, limits, perturbed=None) -> None:
        if spec.confidence:
            reference = None if perturbed is None else OutputComparison.of(perturbed.confidence, torch_side.confidence, limits[0])
            rows.append(OutputComparison.of(onnx.confidence, torch_side.confidence, *limits, reference=reference))

    def open_loop(left, right, prev: np.ndarray | None) -> None:
        """Each output on its own bounds: a diluted percentile or a failure nobody can attribute helps no one."""
        onnx, reference = onnx_run(left, right, prev), torch_run(left, right, prev)
        result.open_loop.append(OutputComparison.of(onnx.shown, reference.shown, tolerance, *open_limits))
        if spec.separate_state:
            result.open_loop_state.append(OutputComparison.of(onnx.state, reference.state, tolerance, *open_limits))
        compare_confidence(onnx, reference, result.open_loop_confidence, confidence_open)

    if spec.is_keyframe:
        for left, right in zip(lefts, rights):
            open_loop(left, right, None)
        return result

    for t in range(1, n):
        open_loop(lefts[t], rights[t], np.ascontiguousarray(clip.disparity[t - 1][None, None]))
    # Closed loop from a shared seed (torch's keyframe state), then each side feeding its own state back,
    # compared on what each shows; beside it, torch from the seed perturbed by the export's own open-loop
    # error: the model's sensitivity.
    seed = torch_run(lefts[0], rights[0], None).state
    if reduced:  # the error every step of the variant makes at most pixels, within its bound
        size = min(float(np.median([c.p99_abs for c in result.open_loop])), tolerance)
    else:  # capped: an export whose single steps are already far off must not buy itself a looser closed loop
        size = min(max([c.max_abs for c in result.open_loop] + [1e-5]), atol * REFERENCE_NOISE_CAP)
    noise = np.random.default_rng(SENSITIVITY_SEED).uniform(-size, size, seed.shape).astype(np.float32)
    torch_state = onnx_state = seed
    perturbed = seed + noise
    for t in range(1, n):
        onnx, reference_run, perturbed_run = (onnx_run(lefts[t], rights[t], onnx_state), torch_run(lefts[t], rights[t], torch_state),
                                              torch_run(lefts[t], rights[t], perturbed))
        onnx_state, torch_state, perturbed = onnx.state, reference_run.state, perturbed_run.state
        reference = OutputComparison.of(perturbed_run.shown, reference_run.shown, tolerance)
        result.closed_loop.append(OutputComparison.of(onnx.shown, reference_run.shown, tolerance, *closed_limits, reference=reference))
        compare_confidence(onnx, reference_run, result.closed_loop_confidence, confidence_closed, perturbed_run)
    return result
