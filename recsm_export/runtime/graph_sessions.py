"""The step graph of one K and the keyframe graph, as sessions on one provider, their ports checked against the manifest."""

from __future__ import annotations

from pathlib import Path

import numpy as np

try:
    from . import manifest as _manifest
    from . import ort_backend as _ort_backend
    from . import providers as _providers
    from . import sessions as _sessions
except ImportError:  # inside a bundle the runtime's modules sit side by side as recsm_<name>.py
    import recsm_manifest as _manifest
    import recsm_ort_backend as _ort_backend
    import recsm_providers as _providers
    import recsm_sessions as _sessions


def check_graph_ports(path: Path, name: str, graph: _manifest.Graph, session) -> None:
    """The ONNX file's inputs and outputs must be the ones the manifest declares (names and shapes)."""
    for side, ports in (("inputs", session.get_inputs()), ("outputs", session.get_outputs())):
        declared = [(p.name, [d if isinstance(d, int) else None for d in p.shape]) for p in getattr(graph, side)]
        actual = [(p.name, [d if isinstance(d, int) else None for d in p.shape]) for p in ports]
        if declared != actual:
            raise _manifest.BundleSchemaError(f"{path}: graph {name!r} declares {side} {declared}, its ONNX file has {actual}")


def check_graphs(bundle_dir: Path, manifest: _manifest.Manifest, step_graph: str, step, keyframe) -> None:
    """The step graph's and the keyframe graph's sessions against the manifest: ports, inputs and output names."""
    graphs, init = manifest.graphs, manifest.init_graph
    where = Path(bundle_dir) / _manifest.MANIFEST
    for name, session in ((step_graph, step), (init, keyframe)):
        check_graph_ports(where, name, graphs[name], session)
    step_ports, key_ports = graphs[step_graph], graphs[init]
    if len(step_ports.inputs) != 3 or len(key_ports.inputs) != 2:
        raise _manifest.BundleSchemaError(f"{where}: a step graph takes (left, right, previous disparity) and the "
                                          "keyframe graph (left, right)")
    # By name, not only by count: a state taken for the disparity (or the reverse) would run without an error.
    allowed = _manifest.OUTPUT_NAMES[manifest.schema_version]
    for name, ports in ((step_graph, step_ports), (init, key_ports)):
        names = tuple(p.name for p in ports.outputs)
        if names not in allowed:
            raise _manifest.BundleSchemaError(f"{where}: graph {name!r} outputs {list(names)}; a schema {manifest.schema_version} "
                                              f"bundle's graphs output {' or '.join(str(list(a)) for a in allowed)}")
    if tuple(p.name for p in step_ports.outputs) != tuple(p.name for p in key_ports.outputs):
        raise _manifest.BundleSchemaError(f"{where}: the step and keyframe graphs must output the same names")


def check_bundle_graphs(bundle_dir: Path, manifest: _manifest.Manifest, k: int | None = None) -> None:
    """`check_graphs` on CPU sessions of the graphs a runner of K (default: the largest) opens: what a process that runs
    no stream itself (the fleet's driver) checks before it writes anything. BundleSchemaError, or ValueError for a K
    the bundle lacks."""
    steps = manifest.step_graphs
    k = manifest.step_k(k)
    graphs, settings = manifest.graphs, _providers.SessionSettings(threads=1)
    step, keyframe = (_sessions.create_session(Path(bundle_dir) / graphs[name].file, settings)
                      for name in (steps[k], manifest.init_graph))
    check_graphs(bundle_dir, manifest, steps[k], step, keyframe)


class GraphSessions:
    """The step graph of one K and the keyframe graph, on one provider, with their input and output
    names read from the manifest. Runs return `GraphOutputs` (shown, state, confidence) by output name.
    On a provider that computes on a device (the table's `state_device`) the state stays there between steps; the
    shown disparity and the confidence come to the host."""

    def __init__(self, bundle_dir: Path, manifest: _manifest.Manifest, step_graph: str, settings: _providers.SessionSettings,
                 files: dict | None = None):
        """files: graph name -> file of the precision variant to run (default: the graphs' own files)."""
        graphs = manifest.graphs
        files = files or {}
        self.settings = settings
        self.device = _providers.spec(settings.provider).state_device
        init = manifest.init_graph
        self.step_file = files.get(step_graph, graphs[step_graph].file)
        self.keyframe_file = files.get(init, graphs[init].file)
        self.step = _sessions.create_session(bundle_dir / self.step_file, settings)
        self.keyframe = _sessions.create_session(bundle_dir / self.keyframe_file, settings)
        check_graphs(bundle_dir, manifest, step_graph, self.step, self.keyframe)
        step_ports, key_ports = graphs[step_graph], graphs[init]
        self.step_inputs = [p.name for p in step_ports.inputs]  # left, right, previous disparity
        self.outputs = [p.name for p in step_ports.outputs]  # disp[, state][, confidence]
        self.keyframe_inputs = [p.name for p in key_ports.inputs]
        self.has_confidence = "confidence" in self.outputs
        self.state_name = "state" if "state" in self.outputs else "disp"

    @property
    def on_device(self) -> bool:
        return self.device != "cpu"

    def to_state(self, disparity: np.ndarray):
        """The recursion's state as the step graph takes it (an OrtValue on the device where the state stays there)."""
        return _ort_backend.to_device(disparity, self.device)

    def state_to_host(self, state) -> np.ndarray | None:
        """The state as a host array (a copy from the device where it lives there; only for a snapshot)."""
        return _ort_backend.to_host(state)

    def run_keyframe(self, left: np.ndarray, right: np.ndarray) -> _sessions.GraphOutputs:
        """Everything on the host."""
        return _sessions.GraphOutputs.of(self.outputs, self.keyframe.run(None, dict(zip(self.keyframe_inputs, (left, right)))))

    def run_step(self, left: np.ndarray, right: np.ndarray, state) -> _sessions.GraphOutputs:
        """The shown disparity and the confidence on the host; the new state where the session keeps it."""
        if not self.on_device:
            return _sessions.GraphOutputs.of(self.outputs, self.step.run(None, dict(zip(self.step_inputs, (left, right, state)))))
        named = _ort_backend.run_bound(self.step, dict(zip(self.step_inputs[:2], (left, right))), {self.step_inputs[2]: state},
                                       self.outputs, self.state_name, self.device)
        shown = named["disp"].numpy()  # one-output graphs: a copy of the state, which stays on the device
        confidence = named["confidence"].numpy() if "confidence" in named else None
        return _sessions.GraphOutputs(shown, named[self.state_name], confidence)
