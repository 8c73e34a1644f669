"""Stage 4: time every graph on every available provider, beside torch eager on the same input."""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from recsm import RecSM
from recsm_export.runtime.providers import ProviderFallbackError, ProviderStatus, ProviderUnavailableError, SessionSettings
from recsm_export.runtime.sessions import create_session

from .graphs import GraphSpec, graph_module
from .torch_to_onnx import as_feeds, example_inputs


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


@dataclass(frozen=True)
class ProfileJob:
    """One graph file on one session: `precision` names the variant for the report."""
    spec: GraphSpec
    path: Path
    settings: SessionSettings
    precision: str = "fp32"


@torch.no_grad()
def profile_graphs(model: RecSM, jobs: list[ProfileJob], providers: list[ProviderStatus], height: int, width: int,
                   runs: int = 10, warmup: int = 2, threads: int = 0) -> ProfileReport:
    """Time every job's session, and torch eager once per graph on the same input."""
    report = ProfileReport(providers=list(providers))
    torch_threads = threads or torch.get_num_threads()
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(torch_threads)
    eager_by_graph: dict[str, Timing] = {}
    try:
        for job in jobs:
            spec = job.spec
            inputs = example_inputs(spec, height, width, seed=1)
            feeds = as_feeds(spec, inputs)
            if spec.name not in eager_by_graph:
                module = graph_module(model, spec)
                for _ in range(warmup):
                    module(*inputs)
                eager_by_graph[spec.name] = Timing.of(_time(lambda: module(*inputs), runs))
            eager = eager_by_graph[spec.name]
            started = time.perf_counter()
            try:
                session = create_session(job.path, job.settings)
            except (ProviderFallbackError, ProviderUnavailableError) as error:
                for status in report.providers:
                    if status.name == job.settings.provider:
                        status.available, status.reason = False, str(error)
                continue
            created = time.perf_counter() - started
            started = time.perf_counter()
            for _ in range(warmup):
                session.run(None, feeds)
            warm = time.perf_counter() - started
            timing = Timing.of(_time(lambda: session.run(None, feeds), runs))
            provider = job.settings.provider
            report.graphs.append(GraphProfile(
                job.path.name, provider, threads or (os.cpu_count() or 1) if provider == "CPUExecutionProvider" else threads,
                created, warm, timing, eager, eager.median_ms / timing.median_ms, job.precision))
    finally:
        torch.set_num_threads(previous_threads)
    return report
