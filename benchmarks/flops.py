"""Count the floating-point work of an ONNX graph (static shapes): the floor a CPU cannot beat.

Conv and MatMul/Gemm are counted exactly as 2 * multiply-accumulates; every other node is counted
as one operation per output element (elementwise work, gathers, softmax...), reported apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from onnx import shape_inference


@dataclass
class FlopCount:
    conv_matmul_flops: float
    other_elementwise_ops: float
    by_op: dict[str, float]

    @property
    def total(self) -> float:
        return self.conv_matmul_flops + self.other_elementwise_ops


def _shapes(model: onnx.ModelProto) -> dict[str, list[int]]:
    inferred = shape_inference.infer_shapes(model)
    shapes = {}
    for info in list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output):
        dims = [d.dim_value if d.HasField("dim_value") else None for d in info.type.tensor_type.shape.dim]
        shapes[info.name] = dims
    for init in inferred.graph.initializer:
        shapes[init.name] = list(init.dims)
    return shapes


def count_flops(path: str | Path) -> FlopCount:
    model = onnx.load(str(path))
    shapes = _shapes(model)
    by_op: dict[str, float] = {}
    dense = other = 0.0
    for node in model.graph.node:
        out = shapes.get(node.output[0])
        if out is None or any(d is None for d in out):
            raise ValueError(f"{path}: shape of {node.output[0]} unknown; count FLOPs on a static-shape graph")
        elements = float(np.prod(out)) if out else 1.0
        if node.op_type == "Conv":
            weight = shapes[node.input[1]]  # [Cout, Cin/group, kh, kw]
            flops = 2.0 * elements * float(np.prod(weight[1:]))
            dense += flops
        elif node.op_type in ("MatMul", "Gemm"):
            a_shape = shapes[node.input[0]]
            transposed = any(attr.name == "transA" and attr.i for attr in node.attribute)
            inner = a_shape[-2] if transposed else a_shape[-1]
            flops = 2.0 * elements * inner
            dense += flops
        else:
            flops = elements
            other += flops
        by_op[node.op_type] = by_op.get(node.op_type, 0.0) + flops
    return FlopCount(dense, other, dict(sorted(by_op.items(), key=lambda kv: -kv[1])))
