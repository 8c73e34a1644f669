"""The torch modules that become ONNX graphs: one step graph per K and the keyframe graph.

Graph inputs are RGB 0..255 float32 [1,3,H,W] and the previous disparity [1,1,H,W] in pixels;
normalisation happens inside the model, so no application can get it wrong. The first output, `disp`, is
the disparity a user sees. When the model's shown output differs from its recursion's state (the
photometric term, recsm/dom.py) a second output, `state`, is what the next step takes as prev_disp. A model
with a confidence (the analytic map, recsm/model/analytic_confidence.py, or the learned head, confidence.py)
outputs `confidence` last.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from torch import nn

from recsm import RecSM


@dataclass(frozen=True)
class GraphSpec:
    """What one exported graph is: its file name, its K (None for the keyframe) and its I/O."""

    name: str
    k: int | None
    separate_state: bool = False  # a second output, the recursion's state, beside the shown disparity
    confidence: bool = False  # a last output, the per-pixel confidence (the model has one)

    @property
    def file(self) -> str:
        return f"{self.name}.onnx"

    @property
    def is_keyframe(self) -> bool:
        return self.k is None

    @property
    def input_names(self) -> tuple[str, ...]:
        return ("left", "right") if self.is_keyframe else ("left", "right", "prev_disp")

    @property
    def output_names(self) -> tuple[str, ...]:
        return ("disp",) + (("state",) if self.separate_state else ()) + (("confidence",) if self.confidence else ())

    def io_description(self, height, width) -> dict:
        image = {"shape": [1, 3, height, width], "dtype": "float32", "meaning": "RGB, 0..255, rectified"}
        disp = {"shape": [1, 1, height, width], "dtype": "float32", "meaning": "left-view disparity in pixels"}
        inputs = [{"name": "left", **image}, {"name": "right", **image}]
        if not self.is_keyframe:
            context = "the previous step's state output (not disp)" if self.separate_state else "previous frame's disparity"
            inputs.append({"name": "prev_disp", **disp, "meaning": f"{context} (the temporal context), pixels"})
        outputs = [{"name": "disp", **disp}]
        if self.separate_state:
            outputs[0]["meaning"] = "left-view disparity in pixels, as shown"
            outputs.append({"name": "state", **disp, "meaning": "the recursion's state: the next step's prev_disp, pixels"})
        if self.confidence:
            outputs.append({"name": "confidence", "shape": [1, 1, height, width], "dtype": "float32",
                            "meaning": "probability in 0..1 that disp at this pixel is within KITTI's rule (error <= 3 px or <= 5 %)"})
        return {"inputs": inputs, "outputs": outputs}

    def for_model(self, model: RecSM) -> "GraphSpec":
        """This graph as `model` exports it: with a state output when what it shows is not its state, and a
        confidence output when the model has one."""
        return dataclasses.replace(self, separate_state=not model.shows_state, confidence=model.has_confidence)


def step_spec(k: int) -> GraphSpec:
    return GraphSpec(name=f"recsm_k{k}", k=k)


KEYFRAME_SPEC = GraphSpec(name="init", k=None)


def graph_outputs(model: RecSM, result):
    """A step's result as the graph outputs it, in GraphSpec.output_names' order: disp[, state][, confidence]."""
    outputs = (result.state,) if model.shows_state else (result.shown, result.state)
    if result.confidence is not None:
        outputs += (result.confidence,)
    return outputs[0] if len(outputs) == 1 else outputs


class StepGraph(nn.Module):
    def __init__(self, model: RecSM, k: int, tiled_correlation: bool = True):
        super().__init__()
        self.model, self.k, self.tiled = model, k, tiled_correlation

    def forward(self, left, right, prev_disp):
        return graph_outputs(self.model, self.model.step(left, right, prev_disp, k=self.k, tiled_correlation=self.tiled))


class KeyframeGraph(nn.Module):
    def __init__(self, model: RecSM, tiled_correlation: bool = True):
        super().__init__()
        self.model, self.tiled = model, tiled_correlation

    def forward(self, left, right):
        return graph_outputs(self.model, self.model.step(left, right, None, tiled_correlation=self.tiled))


def graph_module(model: RecSM, spec: GraphSpec, tiled_correlation: bool = True) -> nn.Module:
    """tiled_correlation=False for symbolic H, W (tiles are sliced at sizes fixed when traced)."""
    graph = KeyframeGraph(model, tiled_correlation) if spec.is_keyframe else StepGraph(model, spec.k, tiled_correlation)
    return graph.eval()
