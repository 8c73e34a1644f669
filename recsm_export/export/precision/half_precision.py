"""fp16 step graphs for GPU providers: weights and activations in fp16, inputs and outputs fp32.

ONNX Runtime's converter keeps its list of ops without fp16 kernels in fp32 and casts around them;
the graph's inputs and outputs stay fp32 so the runner feeds every variant alike. fp16 carries 11
bits of mantissa, a disparity of 100 px to 0.06 px.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import onnx


@dataclass
class HalfPrecisionResult:
    file: str
    seconds: float


def convert_step_graph(fp32_path: Path, out_path: Path) -> HalfPrecisionResult:
    from onnxruntime.transformers.float16 import convert_float_to_float16

    started = time.perf_counter()
    model = onnx.load(str(fp32_path))
    half = convert_float_to_float16(model, keep_io_types=True)
    _sort_topologically(half.graph)  # the converter appends its input casts after their consumers
    half.metadata_props.add(key="recsm.precision", value="fp16 (inputs and outputs fp32)")
    onnx.checker.check_model(half)
    onnx.save(half, str(out_path))
    return HalfPrecisionResult(out_path.name, time.perf_counter() - started)


def _sort_topologically(graph: onnx.GraphProto) -> None:
    available = {i.name for i in graph.input} | {i.name for i in graph.initializer} | {""}
    pending, ordered = list(graph.node), []
    while pending:
        ready = [n for n in pending if all(name in available for name in n.input)]
        if not ready:
            raise ValueError(f"the fp16 graph has a cycle or an undefined input near node {pending[0].name!r}")
        for node in ready:
            available.update(node.output)
        ordered += ready
        ready_ids = {id(n) for n in ready}
        pending = [n for n in pending if id(n) not in ready_ids]
    del graph.node[:]
    graph.node.extend(ordered)
