"""Stage 2: onnxsim. A simplifier failure keeps the unsimplified graph and is reported, never fatal."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import onnx

from .torch_to_onnx import check_graph


@dataclass
class SimplifyResult:
    file: str
    simplified: bool
    nodes_before: int
    nodes_after: int
    seconds: float
    error: str | None = None


def simplify_graph(path: Path) -> SimplifyResult:
    started = time.perf_counter()
    original = onnx.load(str(path))
    before = len(original.graph.node)
    try:
        from onnxsim import simplify

        simplified, ok = simplify(original, check_n=0, certify=False)
        if not ok:
            raise RuntimeError("onnxsim reported that the simplified graph may differ")
        onnx.save(simplified, str(path))
        check_graph(path)
    except Exception as error:  # any simplifier bug: keep the graph we had
        onnx.save(original, str(path))
        return SimplifyResult(path.name, False, before, before, time.perf_counter() - started, f"{type(error).__name__}: {error}")
    return SimplifyResult(path.name, True, before, len(simplified.graph.node), time.perf_counter() - started)
