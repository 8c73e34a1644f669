"""ONNX Runtime execution providers as data, and their status on this machine: the table and nothing else.

Which providers the toolkit knows (in preference order), their aliases, the precisions each can be asked for, the
device a session's state can stay on between runs, and whether each is usable here and why not. Sessions are made
in sessions.py (ONNX Runtime's in ort_backend.py, OpenVINO's own runtime in openvino_backend.py).

OpenVINO comes as a plugin library (PyPI `onnxruntime-ep-openvino`, the `[openvino]` extra) beside
the stock onnxruntime wheel: it is registered with `onnxruntime.register_execution_provider_library`
the first time it is asked about, and sessions reach it through its enumerated devices.

Imports onnxruntime only: every bundle carries a verbatim copy of this file (as
`recsm_providers.py`) beside runner.py.
"""

from __future__ import annotations

import importlib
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
    device: str  # "cpu" or "gpu": the kind of hardware it computes on
    precisions: tuple[str, ...]  # compute precisions it can be asked for on an fp32 graph (first: its exact one)
    plugin: str = ""  # Python package that carries the provider as a plugin library
    state_device: str = "cpu"  # the ONNX Runtime device its sessions' state is bound to between runs (OrtValue's name)
    install: str = ""  # how a user gets it, for the reason it is absent


# Preference order: the first available one is the default where a bundle says nothing else.
PROVIDERS: tuple[ProviderSpec, ...] = (
    ProviderSpec("TensorrtExecutionProvider", ("tensorrt", "trt"), "gpu", ("fp32", "fp16"), state_device="cuda",
                 install="onnxruntime-gpu with TensorRT on a machine with an NVIDIA GPU"),
    ProviderSpec("CUDAExecutionProvider", ("cuda",), "gpu", ("fp32",), state_device="cuda",
                 install="onnxruntime-gpu on a machine with an NVIDIA GPU"),
    # ONNX Runtime's plugin where it offers a device, else OpenVINO's own runtime (openvino_backend.py): one provider.
    ProviderSpec("OpenVINOExecutionProvider", ("openvino", "ov"), "cpu", ("fp32", "bf16", "fp16"), plugin="onnxruntime_ep_openvino",
                 install="pip install 'recsm-deploy[openvino]' (the onnxruntime-ep-openvino plugin and openvino)"),
    ProviderSpec("CPUExecutionProvider", ("cpu",), "cpu", ("fp32",)),
)
CPU = "CPUExecutionProvider"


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


def runtime_name(provider: str) -> str:
    """Which runtime runs this provider's sessions here, with its version (what a manifest records per variant)."""
    state = status(provider)
    if state.runtime == "openvino":
        return f"openvino {_openvino_backend.version()}"
    return f"onnxruntime {ort.__version__}"
