"""The one session interface: every session of the toolkit comes from `create_session`, and a graph's run by role.

A session offers `run(output_names, feeds)`, `get_inputs()`, `get_outputs()` (ports with `name` and `shape`) and
`get_providers()`, whatever runs it: ONNX Runtime (ort_backend.py, with I/O binding for state kept on a device) or
OpenVINO's own runtime (openvino_backend.py, where ONNX Runtime's plugin offers no device for this CPU). Export
validation, profiling, the accuracy gate, the benchmarks and the runner all call `create_session`, so a provider's
options, its precision hint and its fallback check are written once. `GraphOutputs` is one run of a graph by role.

Imports onnxruntime only (through the backends): every bundle carries a copy of this file (as `recsm_sessions.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

try:
    from . import openvino_backend as _openvino_backend
    from . import ort_backend as _ort_backend
    from . import providers as _providers
except ImportError:  # inside a bundle, beside runner.py
    import recsm_openvino_backend as _openvino_backend
    import recsm_ort_backend as _ort_backend
    import recsm_providers as _providers


@dataclass
class GraphOutputs:
    """One run of a graph by role: the disparity shown, the state fed back (the shown one where the graph has no
    `state` output), and the confidence (None where the graph has none)."""
    shown: object
    state: object
    confidence: object = None

    @classmethod
    def of(cls, names, values) -> "GraphOutputs":
        named = dict(zip(names, values))
        return cls(named["disp"], named.get("state", named["disp"]), named.get("confidence"))


def create_session(path, settings: _providers.SessionSettings = _providers.SessionSettings()):
    """A session for the ONNX file at `path` on the provider and precision `settings` name.

    Raises ProviderUnavailableError (with the reason) for a provider that is not usable here,
    ValueError for a precision the provider cannot be asked for, and ProviderFallbackError when
    ONNX Runtime would run the graph on another provider than the one asked for."""
    provider = _providers.spec(settings.provider)
    if settings.precision not in provider.precisions:
        raise ValueError(f"{provider.name} cannot be asked for {settings.precision}; it offers {', '.join(provider.precisions)}")
    state = _providers.status(provider.name)
    if not state.available:
        raise _providers.ProviderUnavailableError(f"{provider.name}: {state.reason}")
    if state.runtime == "openvino":
        return _openvino_backend.OpenVINOSession(path, settings.precision, settings.threads)
    return _ort_backend.create(path, settings)
