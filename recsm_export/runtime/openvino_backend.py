"""OpenVINO's own runtime as a session backend, for the CPUs where ONNX Runtime's OpenVINO plugin offers no device.

The onnxruntime-ep-openvino plugin registers everywhere but offers a device only for Intel hardware (it matches
the vendor id), so on an AMD CPU (two AMD EPYCs, measured) it offers none, while OpenVINO's runtime (PyPI
`openvino`) sees the CPU and runs the same ONNX files, bf16 included where the CPU computes it.
`OpenVINOSession` compiles one ONNX file with the precision hint a bundle's session names and offers the part of
onnxruntime.InferenceSession the toolkit uses (`run`, `get_inputs`, `get_outputs` with the manifest's `Port`s,
`get_providers`): the session interface of sessions.py, so the runner, validation, profiling and the accuracy gate
treat it like any session. It keeps no state on a device (the CPU's memory is the host's), so it needs no binding.

`openvino` is imported by name when first needed: a bundle carries this file, and a machine without the
package never loads it.
"""

from __future__ import annotations

import importlib

import numpy as np

try:
    from . import manifest as _manifest
except ImportError:  # inside a bundle, beside runner.py
    import recsm_manifest as _manifest

PROVIDER = "OpenVINOExecutionProvider"  # the provider this backend stands in for
HINTS = {"fp32": "f32", "bf16": "bf16", "fp16": "f16"}  # OpenVINO's INFERENCE_PRECISION_HINT values

_runtime = {}  # the imported package and its Core, once per process


def _core():
    if "core" not in _runtime:
        openvino = importlib.import_module("openvino")
        _runtime["openvino"], _runtime["core"] = openvino, openvino.Core()
    return _runtime["core"]


def unavailable_reason() -> str:
    """"" when OpenVINO's runtime is installed and sees a CPU, else why not."""
    try:
        core = _core()
    except ImportError:
        return "the openvino package is not installed (pip install 'recsm-deploy[openvino]')"
    except Exception as error:  # a broken install must not break the toolkit
        return f"openvino could not start: {error}"
    if "CPU" not in core.available_devices:
        return f"openvino sees no CPU device (devices: {', '.join(core.available_devices) or 'none'})"
    return ""


def precision_unavailable_reason(precision: str) -> str:
    """"" when this CPU computes `precision` natively in OpenVINO, else why not (a bf16 or fp16 hint on a CPU without
    that arithmetic is quietly compiled as f32)."""
    needed = {"bf16": "BF16", "fp16": "FP16"}.get(precision)
    if needed is None:
        return ""
    capabilities = list(_core().get_property("CPU", "OPTIMIZATION_CAPABILITIES"))
    if needed in capabilities:
        return ""
    return f"this CPU has no {precision} arithmetic for OpenVINO (its capabilities: {', '.join(capabilities)}), which would run it as f32"


def version() -> str:
    _core()
    return str(_runtime["openvino"].__version__)


def _ports(nodes) -> list[_manifest.Port]:
    ports = []
    for node in nodes:
        shape = [d.get_length() if d.is_static else "dynamic" for d in node.get_partial_shape()]
        ports.append(_manifest.Port(node.get_any_name(), shape))
    return ports


class OpenVINOSession:
    """One ONNX file compiled for OpenVINO's CPU plugin; run() takes and returns numpy arrays as onnxruntime does."""

    def __init__(self, path, precision: str = "fp32", threads: int = 0):
        core = _core()
        config = {"INFERENCE_PRECISION_HINT": HINTS[precision], "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        model = core.read_model(str(path))
        # Names from the ONNX file, read before compiling: what the manifest's ports are checked against.
        self._inputs, self._outputs = _ports(model.inputs), _ports(model.outputs)
        self.compiled = core.compile_model(model, "CPU", config)
        # OpenVINO takes the hint as a wish: a CPU without bf16 (or fp16) arithmetic compiles f32 and says nothing, and
        # such a "bf16" session would be listed, gated and timed as a variant it is not.
        ran = self.compiled.get_property("INFERENCE_PRECISION_HINT")
        ran = ran.get_type_name() if hasattr(ran, "get_type_name") else str(ran)
        if ran != HINTS[precision]:
            raise RuntimeError(f"OpenVINO compiled this {precision} session as {ran}: {precision_unavailable_reason(precision) or 'the hint was not taken'}")
        self.request = self.compiled.create_infer_request()
        self.precision = precision

    def get_inputs(self) -> list[_manifest.Port]:
        return self._inputs

    def get_outputs(self) -> list[_manifest.Port]:
        return self._outputs

    def get_providers(self) -> list[str]:
        return [PROVIDER]

    def run(self, output_names, feeds: dict) -> list[np.ndarray]:
        """Like InferenceSession.run: outputs in `output_names`' order (all, in the graph's order, for None). Copies:
        the request reuses its buffers on the next run."""
        results = self.request.infer({name: np.ascontiguousarray(value) for name, value in feeds.items()})
        # A port can carry several tensor names (the graph's output and an inner tensor it aliases), and which one
        # get_any_name() picks changes when compiling: look every name up.
        by_name = {name: value for port, value in results.items() for name in port.get_names()}
        return [np.array(by_name[name], copy=True) for name in (output_names or [p.name for p in self._outputs])]
