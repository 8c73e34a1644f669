"""Which ONNX Runtime execution providers exist here, in preference order, with options.

Provider options follow ONNX Runtime's documented names. A session created for a provider is
checked to really run on it: ONNX Runtime silently falls back to CPU when, for example, CUDA
libraries are missing, and a CPU timing must never be reported under a GPU's name.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass

import onnxruntime as ort

PREFERENCE = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
SHORT_NAMES = {"cpu": "CPUExecutionProvider", "cuda": "CUDAExecutionProvider", "tensorrt": "TensorrtExecutionProvider", "trt": "TensorrtExecutionProvider"}


class ProviderFallbackError(RuntimeError):
    """A session asked for one provider and got another."""


@dataclass
class ProviderStatus:
    name: str
    available: bool
    reason: str = ""


def canonical(name: str) -> str:
    return SHORT_NAMES.get(name.lower(), name)


def available_providers() -> list[str]:
    """Providers this onnxruntime build offers that the toolkit can use, best first."""
    offered = set(ort.get_available_providers())
    return [p for p in PREFERENCE if p in offered]


def resolve(requested: list[str] | None) -> list[ProviderStatus]:
    """Requested names (short or full) -> status each; None means every available one."""
    offered = ort.get_available_providers()
    if not requested:
        return [ProviderStatus(p, True) for p in available_providers()]
    statuses = []
    for name in (canonical(r) for r in requested):
        if name in offered and name in PREFERENCE:
            statuses.append(ProviderStatus(name, True))
        elif name in offered:
            statuses.append(ProviderStatus(name, False, f"{name} is offered by onnxruntime but not supported by this toolkit"))
        else:
            build = "GPU" if "CUDAExecutionProvider" in offered else "CPU-only"
            statuses.append(ProviderStatus(name, False, f"not offered by this onnxruntime {ort.__version__} build ({build}; offers {', '.join(offered)})"))
    return statuses


def provider_entry(name: str):
    if name == "TensorrtExecutionProvider":
        cache = tempfile.mkdtemp(prefix="recsm-trt-")
        return (name, {"trt_fp16_enable": False, "trt_engine_cache_enable": True, "trt_engine_cache_path": cache})
    return (name, {})


def create_session(path, provider: str, threads: int = 0) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if threads:
        options.intra_op_num_threads = threads
    chain = [provider_entry(provider)]
    if provider != "CPUExecutionProvider":
        chain.append("CPUExecutionProvider")  # for the few nodes a GPU provider does not take
    session = ort.InferenceSession(str(path), sess_options=options, providers=chain)
    if session.get_providers()[0] != provider:
        raise ProviderFallbackError(f"asked for {provider}, the session runs on {session.get_providers()[0]}")
    return session
