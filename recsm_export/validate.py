"""Stage 3: prove numerically that each ONNX graph computes what the torch model computes.

Inputs are generated stereo frames (a scene with exact disparity), not only noise. Step graphs are
compared open loop (the same context to both sides: the previous frame's ground truth) and closed
loop: each side feeds its own previous output back for N frames, as a deployment does, so errors
that compound through the recursion show.

Open loop, every pixel of every frame must be within atol. Closed loop, 99 % of the pixels must be
within atol and none beyond CLOSED_LOOP_MAX_FACTOR x atol: a recursion amplifies float rounding at
a few unstable pixels (where the soft-argmin is split between two candidates) frame after frame,
and a max-only test then rejects a graph whose mean error is 1e-4 px; a systematic error still
moves the 99th percentile, and a runaway pixel still exceeds the bound.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from recsm import RecSM
from recsm.data.synthetic import StereoClip, generate_clip

from .graphs import GraphSpec

VALIDATION_SEED = 424_242  # a generated scene used only for numerical validation
CLOSED_LOOP_MAX_FACTOR = 10.0


class ValidationError(RuntimeError):
    """ONNX and torch disagree beyond tolerance; the message names graph, frame and error."""


@dataclass
class OutputComparison:
    """Like Polygraphy's OutputCompareResult: the figures and the tolerance that would have passed."""

    max_abs: float
    mean_abs: float
    p99_abs: float
    max_rel: float  # |onnx - torch| / max(|torch|, 1 px)
    smallest_passing_atol: float
    atol: float  # bound on the 99th percentile, and on the max unless max_limit is larger
    max_limit: float
    passed: bool

    @classmethod
    def of(cls, onnx_out: np.ndarray, torch_out: np.ndarray, atol: float, max_limit: float | None = None) -> "OutputComparison":
        max_limit = atol if max_limit is None else max_limit
        if onnx_out.shape != torch_out.shape:
            raise ValidationError(f"output shape {onnx_out.shape} differs from torch's {torch_out.shape}")
        diff = np.abs(onnx_out.astype(np.float64) - torch_out.astype(np.float64))
        if not np.all(np.isfinite(diff)):
            diff = np.where(np.isfinite(diff), diff, np.inf)
        max_abs, p99 = float(diff.max()), float(np.percentile(diff, 99))
        smallest = max(p99, max_abs * atol / max_limit)
        return cls(max_abs, float(diff.mean()), p99, float((diff / np.maximum(np.abs(torch_out), 1.0)).max()),
                   smallest, atol, max_limit, max_abs <= max_limit and p99 <= atol)


@dataclass
class GraphValidation:
    file: str
    height: int
    width: int
    open_loop: list[OutputComparison] = field(default_factory=list)
    closed_loop: list[OutputComparison] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.open_loop + self.closed_loop)

    @property
    def worst_max_abs(self) -> float:
        return max(c.max_abs for c in self.open_loop + self.closed_loop)

    def first_failure(self) -> str | None:
        for mode, rows in (("open loop", self.open_loop), ("closed loop", self.closed_loop)):
            for frame, c in enumerate(rows):
                if not c.passed:
                    return (f"{self.file} at {self.height}x{self.width}: {mode} frame {frame}: max abs error "
                            f"{c.max_abs:.3g} px (limit {c.max_limit:.3g}), p99 {c.p99_abs:.3g} px (atol {c.atol:.3g}), "
                            f"mean {c.mean_abs:.3g}")
        return None

    def to_dict(self) -> dict:
        return {"file": self.file, "height": self.height, "width": self.width, "passed": self.passed,
                "worst_max_abs": self.worst_max_abs,
                "open_loop": [asdict(c) for c in self.open_loop], "closed_loop": [asdict(c) for c in self.closed_loop]}


def validation_clip(height: int, width: int, frames: int) -> StereoClip:
    return generate_clip(VALIDATION_SEED, height, width, frames)


def _image(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(array.transpose(2, 0, 1)[None].astype(np.float32))


def _cpu_session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@torch.no_grad()
def validate_graph(model: RecSM, spec: GraphSpec, path: Path, clip: StereoClip, atol: float) -> GraphValidation:
    """Keyframe graph: open loop on every frame. Step graph: open loop, then closed loop over the clip."""
    model.eval()
    session = _cpu_session(path)
    n, h, w = clip.disparity.shape
    result = GraphValidation(path.name, h, w)
    lefts = [_image(f) for f in clip.left]
    rights = [_image(f) for f in clip.right]
    if spec.is_keyframe:
        for left, right in zip(lefts, rights):
            onnx_out = session.run(None, {"left": left, "right": right})[0]
            torch_out = model.keyframe(torch.from_numpy(left), torch.from_numpy(right)).numpy()
            result.open_loop.append(OutputComparison.of(onnx_out, torch_out, atol))
        return result

    def step_both(left, right, torch_prev: np.ndarray, onnx_prev: np.ndarray):
        onnx_out = session.run(None, {"left": left, "right": right, "prev_disp": onnx_prev})[0]
        torch_out = model(torch.from_numpy(left), torch.from_numpy(right), torch.from_numpy(torch_prev), k=spec.k).numpy()
        return onnx_out, torch_out

    for t in range(1, n):
        context = np.ascontiguousarray(clip.disparity[t - 1][None, None])
        onnx_out, torch_out = step_both(lefts[t], rights[t], context, context)
        result.open_loop.append(OutputComparison.of(onnx_out, torch_out, atol))
    # Closed loop from a shared seed (torch's keyframe output), then each side on its own.
    seed = model.keyframe(torch.from_numpy(lefts[0]), torch.from_numpy(rights[0])).numpy()
    torch_prev = onnx_prev = seed
    for t in range(1, n):
        onnx_prev, torch_prev = step_both(lefts[t], rights[t], torch_prev, onnx_prev)
        result.closed_loop.append(OutputComparison.of(onnx_prev, torch_prev, atol, CLOSED_LOOP_MAX_FACTOR * atol))
    return result
