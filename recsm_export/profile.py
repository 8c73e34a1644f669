"""Stage 4: time every graph on every available provider, beside torch eager on the same input."""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from recsm import RecSM

from .export import as_feeds, example_inputs
from .graphs import GraphSpec, graph_module
from .providers import ProviderFallbackError, ProviderStatus, ProviderUnavailableError, SessionSettings, create_session


@dataclass
class Timing:
    median_ms: float
    p90_ms: float
    p99_ms: float
    min_ms: float
    max_ms: float
    fps: float
    runs: int

    @classmethod
    def of(cls, seconds: list[float]) -> "Timing":
        ms = np.asarray(seconds) * 1000
        median = float(np.median(ms))
        return cls(median, float(np.percentile(ms, 90)), float(np.percentile(ms, 99)), float(ms.min()), float(ms.max()),
                   1000.0 / median if median > 0 else float("inf"), len(seconds))


@dataclass
class GraphProfile:
    file: str
    provider: str
    threads: int
    session_create_s: float
    warmup_s: float
    onnxruntime: Timing
    torch_eager: Timing
    torch_over_onnxruntime: float  # > 1: ONNX Runtime is faster
    precision: str = "fp32"


@dataclass
class ProfileReport:
    providers: list[ProviderStatus] = field(default_factory=list)
    graphs: list[GraphProfile] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"providers": [asdict(p) for p in self.providers], "graphs": [asdict(g) for g in self.graphs]}


def _time(fn, runs: int) -> list[float]:
    out = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        out.append(time.perf_counter() - started)
    return out


@torch.no_grad()
def profile_graphs(
    model: RecSM, graphs: list[tuple[GraphSpec, Path]], providers: list[ProviderStatus], height: int, width: int,
    runs: int = 10, warmup: int = 2, threads: int = 0, precisions: dict[str, list[str]] | None = None,
) -> ProfileReport:
    """precisions: per provider name, the precisions to time it at (default fp32 only)."""
    report = ProfileReport(providers=list(providers))
    torch_threads = threads or torch.get_num_threads()
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(torch_threads)
    try:
        for spec, path in graphs:
            inputs = example_inputs(spec, height, width, seed=1)
            feeds = as_feeds(spec, inputs)
            module = graph_module(model, spec)
            for _ in range(warmup):
                module(*inputs)
            eager = Timing.of(_time(lambda: module(*inputs), runs))
            for status, precision in ((s, p) for s in providers for p in (precisions or {}).get(s.name, ["fp32"])):
                if not status.available:
                    continue
                started = time.perf_counter()
                try:
                    session = create_session(path, SessionSettings(status.name, precision, threads=threads))
                except (ProviderFallbackError, ProviderUnavailableError) as error:
                    status.available, status.reason = False, str(error)
                    continue
                created = time.perf_counter() - started
                started = time.perf_counter()
                for _ in range(warmup):
                    session.run(None, feeds)
                warm = time.perf_counter() - started
                timing = Timing.of(_time(lambda: session.run(None, feeds), runs))
                report.graphs.append(GraphProfile(
                    path.name, status.name, threads or (os.cpu_count() or 1) if status.name == "CPUExecutionProvider" else threads,
                    created, warm, timing, eager, eager.median_ms / timing.median_ms, precision))
    finally:
        torch.set_num_threads(previous_threads)
    return report
