"""ONNX Runtime as a session backend: a session made for one provider, and runs that keep the state on its device.

`create` makes the InferenceSession with the provider's options (ONNX Runtime's documented names; OpenVINO's plugin
through its enumerated devices, with its precision hint) and checks that it really runs on the provider it asked for:
ONNX Runtime silently falls back to CPU when, for example, CUDA libraries are missing, and a CPU timing must never
be reported under a GPU's name. `to_device`, `to_host` and `run_bound` are I/O binding: a step's state bound to the
device the provider computes on (the table's `state_device`: CUDA's and TensorRT's "cuda", any device ONNX Runtime
binds), what a user reads to the host.

Imports onnxruntime only: every bundle carries a copy of this file (as `recsm_ort_backend.py`).
"""

from __future__ import annotations

import json
import tempfile

import numpy as np
import onnxruntime as ort

try:
    from . import providers as _providers
except ImportError:  # inside a bundle, beside runner.py
    import recsm_providers as _providers

# OpenVINO's INFERENCE_PRECISION_HINT values; unless told f32 it picks bf16 by itself on CPUs with AMX.
_OPENVINO_HINTS = {"fp32": "f32", "bf16": "bf16", "fp16": "f16"}


def _session_options(settings) -> ort.SessionOptions:
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if settings.threads:
        options.intra_op_num_threads = settings.threads
    if settings.stop_spinning:
        options.add_session_config_entry("session.force_spinning_stop", "1")
    if settings.profile_prefix:
        options.enable_profiling = True
        options.profile_file_prefix = settings.profile_prefix
    return options


def create(path, settings: _providers.SessionSettings) -> ort.InferenceSession:
    """An InferenceSession for the ONNX file at `path` on the provider and precision `settings` name (checked usable
    by sessions.create_session); ProviderFallbackError when ONNX Runtime would run it on another provider."""
    provider = _providers.spec(settings.provider)
    options = _session_options(settings)
    if provider.plugin:
        config = {"INFERENCE_PRECISION_HINT": _OPENVINO_HINTS[settings.precision]}
        if settings.threads:
            config["INFERENCE_NUM_THREADS"] = str(settings.threads)
        devices = [d for d in _providers._devices(provider) if d.device.type == ort.OrtHardwareDeviceType.CPU][:1] or _providers._devices(provider)[:1]
        options.add_provider_for_devices(devices, {"load_config": json.dumps({"CPU": config})})
        session = ort.InferenceSession(str(path), sess_options=options)
    else:
        chain = [_provider_entry(provider, settings)]
        if provider.name != _providers.CPU:
            chain.append(_providers.CPU)  # for the few nodes a GPU provider does not take
        session = ort.InferenceSession(str(path), sess_options=options, providers=chain)
    if session.get_providers()[0] != provider.name:
        raise _providers.ProviderFallbackError(f"asked for {provider.name}, the session runs on {session.get_providers()[0]}")
    return session


def _provider_entry(provider, settings):
    if provider.name == "TensorrtExecutionProvider":
        cache = tempfile.mkdtemp(prefix="recsm-trt-")
        return (provider.name, {"trt_fp16_enable": settings.precision == "fp16", "trt_engine_cache_enable": True,
                                "trt_engine_cache_path": cache})
    return (provider.name, {})


def to_device(array: np.ndarray, device: str):
    """The array where a bound run takes it: an OrtValue on `device` (an ONNX Runtime device name), or itself on the
    host."""
    return array if device == "cpu" else ort.OrtValue.ortvalue_from_numpy(array, device, 0)


def to_host(value) -> np.ndarray | None:
    """A host array (a copy from the device where the value lives there)."""
    return value.numpy() if isinstance(value, ort.OrtValue) else value


def run_bound(session, inputs: dict, kept: dict, outputs: list[str], kept_output: str, device: str) -> dict:
    """One run with I/O binding: `inputs` from the host, `kept` (OrtValues on `device`) as they are; `kept_output`
    stays on `device`, every other output comes to the host. Returns each output by name."""
    binding = session.io_binding()
    for name, value in inputs.items():
        binding.bind_cpu_input(name, value)
    for name, value in kept.items():
        binding.bind_ortvalue_input(name, value if isinstance(value, ort.OrtValue) else to_device(value, device))
    for name in outputs:
        if name == kept_output:
            binding.bind_output(name, device, 0)
        else:
            binding.bind_output(name, "cpu")
    session.run_with_iobinding(binding)
    return dict(zip(outputs, binding.get_outputs()))
