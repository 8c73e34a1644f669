"""ONNX Runtime execution providers as data, and the one factory every session comes from.

Export validation, profiling, the benchmarks and the runtime all call `create_session`, so a
provider's options, its precision hint and its fallback check are written once. Provider options
follow ONNX Runtime's documented names. A session is checked to really run on the provider it asked
for: ONNX Runtime silently falls back to CPU when, for example, CUDA libraries are missing, and a
CPU timing must never be reported under a GPU's name.

OpenVINO comes as a plugin library (PyPI `onnxruntime-ep-openvino`, the `[openvino]` extra) beside
the stock onnxruntime wheel: it is registered with `onnxruntime.register_execution_provider_library`
the first time it is asked about, and sessions reach it through its enumerated devices.

Imports onnxruntime only: every bundle carries a verbatim copy of this file (as
`recsm_providers.py`) beside runner.py.
"""

from __future__ import annotations

import importlib
import json
import tempfile
from dataclasses import dataclass

import onnxruntime as ort

try:
    from . import openvino_backend as _openvino_backend
except ImportError:  # inside a bundle, beside runner.py
    import recsm_openvino_backend as _openvino_backend


@dataclass(frozen=True)
class ProviderSpec:
    name: str  # ONNX Runtime's name
    aliases: tuple[str, ...]  # what a user types: --providers cpu,openvino
    device: str  # "cpu" or "gpu": where a session's inputs and outputs can stay between runs
    precisions: tuple[str, ...]  # compute precisions it can be asked for on an fp32 graph (first: its exact one)
    plugin: str = ""  # Python package that carries the provider as a plugin library
    install: str = ""  # how a user gets it, for the reason it is absent


# Preference order: the first available one is the default where a bundle says nothing else.
PROVIDERS: tuple[ProviderSpec, ...] = (
    ProviderSpec("TensorrtExecutionProvider", ("tensorrt", "trt"), "gpu", ("fp32", "fp16"),
                 install="onnxruntime-gpu with TensorRT on a machine with an NVIDIA GPU"),
    ProviderSpec("CUDAExecutionProvider", ("cuda",), "gpu", ("fp32",), install="onnxruntime-gpu on a machine with an NVIDIA GPU"),
    # ONNX Runtime's plugin where it offers a device, else OpenVINO's own runtime (openvino_backend.py): one provider.
    ProviderSpec("OpenVINOExecutionProvider", ("openvino", "ov"), "cpu", ("fp32", "bf16", "fp16"), plugin="onnxruntime_ep_openvino",
                 install="pip install 'recsm-deploy[openvino]' (the onnxruntime-ep-openvino plugin and openvino)"),
    ProviderSpec("CPUExecutionProvider", ("cpu",), "cpu", ("fp32",)),
)
CPU = "CPUExecutionProvider"
# OpenVINO's INFERENCE_PRECISION_HINT values; unless told f32 it picks bf16 by itself on CPUs with AMX.
_OPENVINO_HINTS = {"fp32": "f32", "bf16": "bf16", "fp16": "f16"}


class ProviderFallbackError(RuntimeError):
    """A session asked for one provider and got another."""


class ProviderUnavailableError(RuntimeError):
    """A provider the toolkit knows is not usable here; the message says why and how to get it."""


@dataclass
class ProviderStatus:
    name: str
    available: bool
    reason: str = ""
    runtime: str = "onnxruntime"  # what runs its sessions: "onnxruntime", or "openvino" (OpenVINO's own runtime)


@dataclass(frozen=True)
class SessionSettings:
    provider: str = CPU
    precision: str = "fp32"  # compute precision asked of the provider; the graph itself stays as exported
    threads: int = 0  # intra-op threads; 0: ONNX Runtime's default (one per core)
    # Worker threads sleep as soon as a run returns instead of spinning: the runtime's video reader
    # and writer threads want those cores between frames.
    stop_spinning: bool = False
    profile_prefix: str = ""  # per-node profiling into files with this prefix (benchmarks/profile_layers.py)


def short_name(provider: str) -> str:
    """CPUExecutionProvider -> CPU: for tables."""
    return provider.replace("ExecutionProvider", "")


def spec(name: str) -> ProviderSpec:
    """A provider by ONNX Runtime name or alias; raises ValueError naming the known ones."""
    lowered = name.lower()
    for provider in PROVIDERS:
        if lowered == provider.name.lower() or lowered in provider.aliases:
            return provider
    known = ", ".join(f"{p.aliases[0]} ({p.name})" for p in PROVIDERS)
    raise ValueError(f"unknown execution provider {name!r}; the toolkit knows {known}")


def canonical(name: str) -> str:
    return spec(name).name


_plugin_errors: dict[str, str] = {}  # plugin package -> why it could not be registered ("" once registered)


def _register_plugin(provider: ProviderSpec) -> str:
    """Register the provider's plugin library once per process; returns "" or why it is unusable."""
    if provider.plugin in _plugin_errors:
        return _plugin_errors[provider.plugin]
    reason = ""
    try:
        package = importlib.import_module(provider.plugin)
        if not any(d.ep_name == provider.name for d in ort.get_ep_devices()):
            ort.register_execution_provider_library(provider.name, package.get_library_path())
    except ImportError:
        reason = f"the {provider.plugin} package is not installed ({provider.install})"
    except Exception as error:  # a broken or mismatched plugin must not break the toolkit
        reason = f"{provider.plugin} could not be registered with onnxruntime {ort.__version__}: {error}"
    _plugin_errors[provider.plugin] = reason
    return reason


def _devices(provider: ProviderSpec) -> list:
    return [d for d in ort.get_ep_devices() if d.ep_name == provider.name]


INTEL_VENDOR_ID = 0x8086  # the OpenVINO plugin offers a device only for hardware of this vendor


def _no_device_reason(provider: ProviderSpec) -> str:
    """Why a registered plugin offers no device: for OpenVINO's, because it matches Intel hardware only."""
    generic = f"{provider.plugin} is registered but offers no device here"
    try:
        hardware = {(d.device.vendor_id, d.device.type.name, d.device.vendor or f"vendor {d.device.vendor_id:#06x}")
                    for d in ort.get_ep_devices()}
    except Exception:  # an onnxruntime whose device records differ: the plain reason
        return generic
    if provider.name == "OpenVINOExecutionProvider" and hardware and all(v != INTEL_VENDOR_ID for v, _, _ in hardware):
        named = ", ".join(sorted({f"{vendor} {kind}" for _, kind, vendor in hardware}))
        return f"{provider.plugin} offers Intel hardware only, and this machine has {named}"
    return generic


def status(name: str) -> ProviderStatus:
    """Is this provider usable here, and if not, why."""
    try:
        provider = spec(name)
    except ValueError as error:
        return ProviderStatus(name, False, str(error))
    if provider.plugin:
        reason = _register_plugin(provider)
        if not reason and _devices(provider):
            return ProviderStatus(provider.name, True)
        reason = reason or _no_device_reason(provider)
        native = _openvino_backend.unavailable_reason()
        if not native:  # the plugin cannot, OpenVINO's own runtime can
            return ProviderStatus(provider.name, True, f"{reason}; OpenVINO's own runtime runs it", runtime="openvino")
        return ProviderStatus(provider.name, False, f"{reason}; and {native}")
    offered = ort.get_available_providers()
    if provider.name in offered:
        return ProviderStatus(provider.name, True)
    build = "GPU" if "CUDAExecutionProvider" in offered else "CPU-only"
    return ProviderStatus(provider.name, False, f"not offered by this onnxruntime {ort.__version__} build ({build}); needs {provider.install}")


def precision_unavailable_reason(state: ProviderStatus, precision: str) -> str:
    """"" when an available provider computes `precision` as asked here; else why not. Only OpenVINO's own runtime
    can tell (it reports the CPU's arithmetic); the other providers refuse an unsupported precision themselves."""
    return _openvino_backend.precision_unavailable_reason(precision) if state.runtime == "openvino" else ""


def table() -> list[ProviderStatus]:
    """Every provider the toolkit knows, in preference order, with its status here."""
    return [status(p.name) for p in PROVIDERS]


def resolve(requested: list[str] | None) -> list[ProviderStatus]:
    """Requested names (aliases or full) -> status each; None means every available one."""
    if not requested:
        return [s for s in table() if s.available]
    return [status(name) for name in requested]


def _session_options(settings: SessionSettings) -> ort.SessionOptions:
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


def runtime_name(provider: str) -> str:
    """Which runtime runs this provider's sessions here, with its version (what a manifest records per variant)."""
    state = status(provider)
    if state.runtime == "openvino":
        return f"openvino {_openvino_backend.version()}"
    return f"onnxruntime {ort.__version__}"


def create_session(path, settings: SessionSettings = SessionSettings()) -> ort.InferenceSession:
    """An InferenceSession for the ONNX file at `path` on the provider and precision `settings` name.

    Raises ProviderUnavailableError (with the reason) for a provider that is not usable here,
    ValueError for a precision the provider cannot be asked for, and ProviderFallbackError when
    ONNX Runtime would run the graph on another provider than the one asked for."""
    provider = spec(settings.provider)
    if settings.precision not in provider.precisions:
        raise ValueError(f"{provider.name} cannot be asked for {settings.precision}; it offers {', '.join(provider.precisions)}")
    state = status(provider.name)
    if not state.available:
        raise ProviderUnavailableError(f"{provider.name}: {state.reason}")
    if state.runtime == "openvino":
        return _openvino_backend.OpenVINOSession(path, settings.precision, settings.threads)
    options = _session_options(settings)
    if provider.plugin:
        config = {"INFERENCE_PRECISION_HINT": _OPENVINO_HINTS[settings.precision]}
        if settings.threads:
            config["INFERENCE_NUM_THREADS"] = str(settings.threads)
        devices = [d for d in _devices(provider) if d.device.type == ort.OrtHardwareDeviceType.CPU][:1] or _devices(provider)[:1]
        options.add_provider_for_devices(devices, {"load_config": json.dumps({"CPU": config})})
        session = ort.InferenceSession(str(path), sess_options=options)
    else:
        chain = [_provider_entry(provider, settings)]
        if provider.name != CPU:
            chain.append(CPU)  # for the few nodes a GPU provider does not take
        session = ort.InferenceSession(str(path), sess_options=options, providers=chain)
    if session.get_providers()[0] != provider.name:
        raise ProviderFallbackError(f"asked for {provider.name}, the session runs on {session.get_providers()[0]}")
    return session


def _provider_entry(provider: ProviderSpec, settings: SessionSettings):
    if provider.name == "TensorrtExecutionProvider":
        cache = tempfile.mkdtemp(prefix="recsm-trt-")
        return (provider.name, {"trt_fp16_enable": settings.precision == "fp16", "trt_engine_cache_enable": True,
                                "trt_engine_cache_path": cache})
    return (provider.name, {})
