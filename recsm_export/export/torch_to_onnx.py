"""Stage 1: torch -> ONNX, with the opset read back and the graph checked.

The TorchScript exporter (dynamo=False) is used: in torch 2.13 the dynamo exporter asked for
opset 17 can silently return opset 18 when its down-conversion fails. Whatever the exporter, the
opset is read back from the file and a mismatch fails the export.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import onnx
import torch

from recsm import RecSM
from recsm_export.errors import ExportError

from .graphs import GraphSpec, graph_module


@dataclass
class ExportResult:
    spec: GraphSpec
    path: Path
    opset: int
    nodes: int
    seconds: float
    dynamic: bool


def example_inputs(spec: GraphSpec, height: int, width: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    generator = torch.Generator().manual_seed(seed)
    left = torch.rand(1, 3, height, width, generator=generator) * 255
    right = torch.rand(1, 3, height, width, generator=generator) * 255
    if spec.is_keyframe:
        return left, right
    return left, right, torch.rand(1, 1, height, width, generator=generator) * 32


def as_feeds(spec: GraphSpec, inputs: tuple[torch.Tensor, ...]) -> dict:
    """The graph's inputs as ONNX Runtime feeds: input name -> numpy array."""
    return {name: t.numpy() for name, t in zip(spec.input_names, inputs)}


def read_opset(model: onnx.ModelProto) -> int:
    for entry in model.opset_import:
        if entry.domain in ("", "ai.onnx"):
            return int(entry.version)
    raise ExportError("the ONNX file declares no default-domain opset")


def export_graph(
    model: RecSM, spec: GraphSpec, path: Path, opset: int, height: int, width: int,
    dynamic: bool = False, metadata: dict[str, str] | None = None,
) -> ExportResult:
    started = time.perf_counter()
    spec = spec.for_model(model)  # the outputs are the model's: a state output where it shows something else
    module = graph_module(model, spec, tiled_correlation=not dynamic)  # correlation tiles are sized at trace time
    dynamic_axes = None
    if dynamic:
        axes = {2: "height", 3: "width"}
        dynamic_axes = {name: axes for name in spec.input_names + spec.output_names}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about shape arithmetic are expected here
        torch.onnx.export(
            module, example_inputs(spec, height, width), str(path), input_names=list(spec.input_names),
            output_names=list(spec.output_names), opset_version=opset, dynamic_axes=dynamic_axes,
            do_constant_folding=True, dynamo=False,
        )
    proto = onnx.load(str(path))
    got = read_opset(proto)
    if got != opset:
        raise ExportError(f"{spec.file}: asked for opset {opset}, the exporter wrote opset {got}")
    annotate(proto, metadata or {})
    onnx.save(proto, str(path))
    check_graph(path)
    return ExportResult(spec, path, got, len(proto.graph.node), time.perf_counter() - started, dynamic)


def annotate(proto: onnx.ModelProto, metadata: dict[str, str]) -> None:
    """Write key facts into metadata_props, so a lone .onnx file still explains itself."""
    existing = {p.key: p for p in proto.metadata_props}
    for key, value in metadata.items():
        if key in existing:
            existing[key].value = str(value)
        else:
            entry = proto.metadata_props.add()
            entry.key, entry.value = key, str(value)


def check_graph(path: Path) -> None:
    """onnx.checker with full check (which includes strict shape inference)."""
    try:
        onnx.checker.check_model(str(path), full_check=True)
        onnx.shape_inference.infer_shapes(onnx.load(str(path)), check_type=True, strict_mode=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as error:
        raise ExportError(f"{path.name}: ONNX checker failed: {error}") from error
