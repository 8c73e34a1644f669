"""Stage 2b: exact graph rewrites that keep ONNX Runtime's CPU provider in its blocked layout.

ONNX Runtime's CPU provider runs convolutions in a channel-blocked layout (NCHWc, 16 channels per
block on AVX-512, 8 on AVX2) and keeps whole chains of convolutions, adds and ReLUs in it. An op
it cannot run blocked gets a reorder to NCHW in front and one back behind it; a convolution whose
input channels are not a multiple of the block runs in plain NCHW through im2col, at about half
the rate. Two patterns in RecSM hit this, and each is rewritten into the same function built from
ops that ORT runs blocked:

* LeakyRelu(a) after an Add (every dilated residual block of the DOM): ORT fuses the Add into the
  convolution and then has no blocked LeakyRelu. Rewritten as y + Relu(-(1 - a) * y), the scaling
  a depthwise 1x1 Conv (equal: y >= 0 gives y, y < 0 gives y - (1 - a) y = a y).
* A Conv fed by a channel Concat whose channel count is not a multiple of 16 (the first aggregation layer
  of every MREM branch and of the keyframe head: 2R+1 costs + features + estimate). Rewritten with
  zero channels appended to the Concat and zero input weights appended to the Conv. Needs a static
  spatial size (the zeros are a constant), so a graph exported with symbolic H, W keeps this Conv.

The padding makes a zero-channel constant and a padded weight per call of a module; identical ones are
merged (merge_duplicate_initializers), or a module that runs several times carries them once per call.

Both rewrites are exact up to float rounding, and validation runs on the rewritten graph. Other
providers (CUDA, TensorRT) run the rewritten graph correctly too; `--no-cpu-layout` keeps the
graph as exported.
"""

from __future__ import annotations

import hashlib
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from onnx import helper, numpy_helper, shape_inference

from .torch_to_onnx import check_graph

CHANNEL_BLOCK = 16  # AVX-512's NCHWc block; a multiple of AVX2's 8, so aligned for both


@dataclass
class LayoutResult:
    file: str
    leaky_relus_rewritten: int
    convs_padded: int
    convs_left_unaligned: int  # misaligned Concat -> Conv kept because the spatial size is symbolic
    seconds: float
    error: str | None = None  # the rewrite failed and the graph was kept as it was
    constants_merged: int = 0  # padded weights and zero channels identical to another call's

    def to_dict(self) -> dict:
        return {"leaky_relus_rewritten": self.leaky_relus_rewritten, "convs_padded": self.convs_padded,
                "convs_left_unaligned": self.convs_left_unaligned, "constants_merged": self.constants_merged, "error": self.error}


def _static_shapes(model: onnx.ModelProto) -> dict[str, list[int]]:
    """Tensor name -> dims, 0 where a dim is symbolic or unknown."""
    graph = model.graph
    infos = list(graph.value_info) + list(graph.input) + list(graph.output)
    return {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim] for v in infos}


def _attribute(node: onnx.NodeProto, name: str, default):
    for attribute in node.attribute:
        if attribute.name == name:
            return helper.get_attribute_value(attribute)
    return default


def align_for_blocked_layout(path: Path) -> LayoutResult:
    """Rewrite the graph at `path` in place; returns what was rewritten. A failure keeps the graph as it was."""
    started = time.perf_counter()
    original = path.read_bytes()
    try:
        return _rewrite(path, started)
    except Exception as error:  # an optimisation must never cost the user the export
        path.write_bytes(original)
        return LayoutResult(path.name, 0, 0, 0, time.perf_counter() - started, f"{type(error).__name__}: {error}")


def _rewrite(path: Path, started: float) -> LayoutResult:
    model = shape_inference.infer_shapes(onnx.load(str(path)))
    graph = model.graph
    shapes = _static_shapes(model)
    producer = {output: node for node in graph.node for output in node.output}
    uses = Counter(name for node in graph.node for name in node.input)
    uses.update(output.name for output in graph.output)
    initializers = {tensor.name: tensor for tensor in graph.initializer}
    nodes: list[onnx.NodeProto] = []
    leaky, padded, unaligned, merged = 0, 0, 0, 0
    for node in graph.node:
        source = producer.get(node.input[0]) if node.input else None
        if node.op_type == "LeakyRelu" and source is not None and source.op_type == "Add":
            channels = (shapes.get(node.input[0]) or [0, 0])[1]
            if channels:
                nodes += _leaky_relu_as_blocked_ops(node, channels, graph)
                leaky += 1
                continue
        if (node.op_type == "Conv" and source is not None and source.op_type == "Concat" and node.input[1] in initializers
                and _attribute(node, "group", 1) == 1 and _attribute(source, "axis", None) in (1, -3)):
            weights = numpy_helper.to_array(initializers[node.input[1]])
            extra = -weights.shape[1] % CHANNEL_BLOCK
            if extra and weights.shape[1] >= 8:  # ORT runs convs with < 8 input channels blocked as they are
                input_shape = shapes.get(node.input[0], [])
                if len(input_shape) != 4 or 0 in input_shape:
                    unaligned += 1
                else:
                    _pad_conv_input(node, source, weights, extra, input_shape, graph, nodes, alone=uses[node.input[0]] == 1)
                    padded += 1
        nodes.append(node)
    if leaky or padded:
        del graph.node[:]
        graph.node.extend(nodes)
        used = {name for node in graph.node for name in node.input}
        kept = [tensor for tensor in graph.initializer if tensor.name in used]
        del graph.initializer[:]
        graph.initializer.extend(kept)
        merged = merge_duplicate_initializers(model)
        del graph.value_info[:]  # shapes changed; ORT and the checker infer them again
        onnx.save(model, str(path))
        check_graph(path)
    return LayoutResult(path.name, leaky, padded, unaligned, time.perf_counter() - started, constants_merged=merged)


def merge_duplicate_initializers(model: onnx.ModelProto) -> int:
    """Every initializer with the same type, shape and bytes as an earlier one is dropped and its uses read
    the earlier one; returns how many were dropped. The padding above makes one zero-channel constant and one
    padded weight per call, so a module that runs several times in a graph (each SCS's branches, the keyframe
    passes) would carry them once per call: the K=3 step's zero channels alone are 1.7 MB each at 384x1248.
    Initializers a caller can see or override (graph inputs and outputs) are left alone, and so is a graph
    with subgraphs, whose nodes could name them too."""
    graph = model.graph
    if any(attribute.type in (onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS)
           for node in graph.node for attribute in node.attribute):
        return 0
    visible = {v.name for v in graph.input} | {v.name for v in graph.output}
    first: dict[tuple, str] = {}
    replaced: dict[str, str] = {}
    for initializer in graph.initializer:
        if initializer.name in visible:
            continue
        content = numpy_helper.to_array(initializer).tobytes()
        key = (initializer.data_type, tuple(initializer.dims), hashlib.sha256(content).digest())
        if key in first:
            replaced[initializer.name] = first[key]
        else:
            first[key] = initializer.name
    if not replaced:
        return 0
    for node in graph.node:
        for index, name in enumerate(node.input):
            if name in replaced:
                node.input[index] = replaced[name]
    kept = [i for i in graph.initializer if i.name not in replaced]
    del graph.initializer[:]
    graph.initializer.extend(kept)
    kept_info = [v for v in graph.value_info if v.name not in replaced]
    del graph.value_info[:]
    graph.value_info.extend(kept_info)
    return len(replaced)


def _leaky_relu_as_blocked_ops(node: onnx.NodeProto, channels: int, graph: onnx.GraphProto) -> list[onnx.NodeProto]:
    alpha = float(_attribute(node, "alpha", 0.01))
    y, name = node.input[0], node.name or node.output[0]
    scale = numpy_helper.from_array(np.full((channels, 1, 1, 1), -(1.0 - alpha), np.float32), f"{name}/negative_scale")
    graph.initializer.append(scale)
    return [
        helper.make_node("Conv", [y, scale.name], [f"{name}/scaled"], name=f"{name}/scale", group=channels, kernel_shape=[1, 1]),
        helper.make_node("Relu", [f"{name}/scaled"], [f"{name}/negative_part"], name=f"{name}/relu"),
        helper.make_node("Add", [y, f"{name}/negative_part"], list(node.output), name=f"{name}/add"),
    ]


def _pad_conv_input(conv: onnx.NodeProto, concat: onnx.NodeProto, weights: np.ndarray, extra: int, input_shape: list[int],
                    graph: onnx.GraphProto, nodes: list[onnx.NodeProto], alone: bool) -> None:
    """Append `extra` zero channels to the Concat feeding `conv` (to a copy if the Concat has other
    consumers) and `extra` zero input channels to the conv's weights (a new initializer: weights may be shared)."""
    name = conv.name or conv.output[0]
    padded_weights = np.concatenate([weights, np.zeros((weights.shape[0], extra, *weights.shape[2:]), weights.dtype)], axis=1)
    graph.initializer.append(numpy_helper.from_array(padded_weights, f"{name}/aligned_weights"))
    conv.input[1] = f"{name}/aligned_weights"
    zeros = numpy_helper.from_array(np.zeros((input_shape[0], extra, *input_shape[2:]), np.float32), f"{name}/zero_channels")
    graph.initializer.append(zeros)
    if alone:
        concat.input.append(zeros.name)
        return
    conv.input[0] = f"{name}/aligned_input"
    nodes.append(helper.make_node("Concat", [*concat.input, zeros.name], [conv.input[0]], name=f"{name}/align", axis=1))
