"""A bundle's manifest.json as a type, and the checks that make a bundle trusted. Standard library only.

This file is copied into every bundle as recsm_manifest.py beside runner.py, so an application reads
and verifies a bundle with exactly the code the toolkit uses. The export writes a `Manifest`
(`to_dict`), and every reader (the runner, the bundle's README, the CLI's tables) gets one from
`load_manifest`, which verifies each listed file's size and sha256 and refuses, with a BundleError
naming the problem, anything malformed: the manifest itself carries no checksum, so every field the
runner relies on is checked here and nowhere else (docs/bundle-format.md).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

# 2: the graphs output the recursion's state apart from the disparity shown (runners that read only 1 would
# feed the shown disparity back, so they must refuse such a bundle); a bundle whose graphs have one output is 1.
# 3: the graphs output a per-pixel confidence last (a runner that read 2 would take it for the state).
SCHEMA_VERSION = 3
READABLE_SCHEMAS = (1, 2, 3)
# What each schema's graphs may output, in order.
OUTPUT_NAMES = {1: (("disp",),), 2: (("disp", "state"),), 3: (("disp", "confidence"), ("disp", "state", "confidence"))}
MANIFEST = "manifest.json"


def schema_for_outputs(names: tuple[str, ...]) -> int:
    """The oldest schema whose graphs output `names` (what an export writes, so older runners still open it)."""
    for version, allowed in OUTPUT_NAMES.items():
        if tuple(names) in allowed:
            return version
    raise ValueError(f"no schema has graphs that output {list(names)}")


class BundleError(ValueError):
    """A bundle that cannot be trusted or used; subclasses say why."""


class BundleMissingFileError(BundleError):
    pass


class BundleChecksumError(BundleError):
    pass


class BundleSchemaError(BundleError):
    pass


class BundleUnsafePathError(BundleError):
    pass


@dataclass(frozen=True)
class Port:
    """One input or output of a graph. A dimension is an int, or a name (str) in a dynamic bundle."""
    name: str
    shape: list
    dtype: str = "float32"
    meaning: str = ""


@dataclass(frozen=True)
class Graph:
    """One ONNX graph of the bundle: a step graph of one K, or the keyframe graph (k None)."""
    file: str
    k: int | None
    inputs: list[Port]
    outputs: list[Port]
    # How the export built it (reported, never needed to run it).
    nodes_before: int | None = None
    nodes_after: int | None = None
    simplified: bool | None = None
    simplify_error: str | None = None
    export_seconds: float | None = None
    cpu_layout: dict | str | None = None

    @property
    def is_keyframe(self) -> bool:
        return self.k is None


@dataclass(frozen=True)
class InputConvention:
    """How frames go in: RGB 0..255 float32 NCHW, normalised inside the graphs, padded to the graph's size."""
    padding_multiple: int
    height: int | None = None  # None: a dynamic bundle
    width: int | None = None
    dynamic: bool = False
    color: str = "RGB"
    range: list = field(default_factory=lambda: [0, 255])
    dtype: str = "float32"
    layout: str = "NCHW"
    normalised_inside: bool = True
    padding: str = "replicate, bottom/right"


@dataclass(frozen=True)
class FileEntry:
    sha256: str
    bytes: int


@dataclass(frozen=True)
class Session:
    """A validated (provider, precision variant) pair the runner may pick, fastest first in the manifest."""
    provider: str
    precision: str
    hint: str = ""  # the compute precision asked of the provider ("" or the precision itself: as the graph is)
    files: dict = field(default_factory=dict)  # graph name -> file this variant runs ({}: the graphs' own)
    validated: bool = True
    accuracy: dict = field(default_factory=dict)
    step_median_ms: float | None = None
    runtime: str = ""  # what validated it: "onnxruntime X" or "openvino X" (OpenVINO's own runtime); "" in older bundles


@dataclass(frozen=True)
class Manifest:
    schema_version: int
    opset: int
    graphs: dict[str, Graph]
    init_graph: str
    input: InputConvention
    files: dict[str, FileEntry]
    # What it is, how it was checked, where it came from: reports for people, free-form tables.
    model: dict = field(default_factory=dict)
    validation: dict = field(default_factory=dict)
    profile: dict | None = None
    provenance: dict = field(default_factory=dict)
    sessions: list[Session] = field(default_factory=list)  # [] in bundles from before precision variants
    variants: dict = field(default_factory=dict)
    # A bundle chosen by `recsm-export --budget-ms`: the budget, every candidate's measured step and dev-clip D1, the
    # choice ({} otherwise). recsm-run warns when its live rate falls below the chosen one's measured rate.
    budget: dict = field(default_factory=dict)

    @property
    def step_graphs(self) -> dict[int, str]:
        """K -> graph name."""
        return {g.k: name for name, g in self.graphs.items() if g.k is not None}

    def step_k(self, k: int | None = None) -> int:
        """The K a runner asked for K runs (None: the largest); ValueError for a K the bundle lacks."""
        steps = self.step_graphs
        chosen = max(steps) if k is None else int(k)
        if chosen not in steps:
            raise ValueError(f"K={chosen} is not in this bundle (it has K = {', '.join(map(str, sorted(steps)))})")
        return chosen

    def budget_step_ms(self, provider: str | None = None) -> float | None:
        """The step time `--budget-ms` measured for this bundle on `provider` (its fastest provider's where it was not
        timed on that one), ms; None for a bundle not chosen by a budget."""
        if not self.budget:
            return None
        chosen = self.budget["chosen"]
        return float(chosen.get("step_ms_per_provider", {}).get(provider, chosen["step_ms"]))

    @property
    def keyframe_graph(self) -> Graph:
        return self.graphs[self.init_graph]

    @property
    def separate_state(self) -> bool:
        """The graphs output `state` (fed back) apart from `disp` (shown): schema 2, and 3 where they have it."""
        return any(p.name == "state" for g in self.graphs.values() for p in g.outputs)

    @property
    def has_confidence(self) -> bool:
        """The graphs output `confidence` (schema 3)."""
        return any(p.name == "confidence" for g in self.graphs.values() for p in g.outputs)

    def to_dict(self) -> dict:
        data = asdict(self)
        order = ("schema_version", "opset", "graphs", "init_graph", "input", "model", "validation", "profile",
                 "provenance", "sessions", "variants", "budget", "files")
        return {key: data[key] for key in order}

    @classmethod
    def from_dict(cls, data, path: str | os.PathLike = MANIFEST) -> "Manifest":
        """The manifest read from JSON, every field the runner relies on checked: BundleSchemaError names the first problem."""
        return _Reader(Path(path)).manifest(data)


class _Reader:
    """Typed reading with one error per problem, naming the manifest and the field."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, what: str):
        raise BundleSchemaError(f"{self.path}: {what}")

    def table(self, value, what: str) -> dict:
        if not isinstance(value, dict):
            self.fail(f"{what} must be a table")
        return value

    def manifest(self, data) -> Manifest:
        version = data.get("schema_version") if isinstance(data, dict) else None
        if version not in READABLE_SCHEMAS:
            self.fail(f"schema version {version!r} is not supported (this runner reads {', '.join(map(str, READABLE_SCHEMAS))})")
        files = data.get("files")
        if not isinstance(files, dict) or not files:
            self.fail("no 'files' table")
        entries = {name: self.file_entry(name, entry) for name, entry in files.items()}
        graphs = data.get("graphs")
        if not isinstance(graphs, dict) or not graphs:
            self.fail("no 'graphs' table")
        typed = {name: self.graph(name, graph, entries) for name, graph in graphs.items()}
        init = data.get("init_graph")
        if init not in typed or typed[init].k is not None:
            self.fail(f"'init_graph' {init!r} is not a keyframe graph of the bundle")
        if not any(g.k is not None for g in typed.values()):
            self.fail("the bundle has no step graph")
        opset = data.get("opset")
        if not isinstance(opset, int) or isinstance(opset, bool):
            self.fail(f"'opset' must be an integer, got {opset!r}")
        self.budget(data.get("budget"))
        sessions = data.get("sessions", [])
        if not isinstance(sessions, list):
            self.fail("'sessions' must list tables with a provider and a precision")
        return Manifest(
            schema_version=version, opset=opset, graphs=typed, init_graph=init, input=self.input(data.get("input")),
            files=entries, model=self.optional_table(data, "model"), validation=self.optional_table(data, "validation"),
            profile=data.get("profile") if isinstance(data.get("profile"), dict) else None,
            provenance=self.optional_table(data, "provenance"), sessions=[self.session(s, typed, entries) for s in sessions],
            variants=self.optional_table(data, "variants"), budget=self.optional_table(data, "budget"))

    def optional_table(self, data: dict, key: str) -> dict:
        value = data.get(key)
        return self.table(value, f"'{key}'") if value is not None else {}

    def budget(self, budget) -> None:
        """Absent or {} (no budget chose the bundle), or a table whose chosen step time is a positive number of ms."""
        if budget is None or budget == {}:
            return
        chosen = budget.get("chosen") if isinstance(budget, dict) else None
        ms = chosen.get("step_ms") if isinstance(chosen, dict) else None
        per_provider = chosen.get("step_ms_per_provider", {}) if isinstance(chosen, dict) else None
        if not _positive(ms) or not isinstance(per_provider, dict) or not all(_positive(v) for v in per_provider.values()):
            self.fail("'budget' must give the chosen bundle's measured step: chosen.step_ms (and step_ms_per_provider) in ms > 0")

    def file_entry(self, name, entry) -> FileEntry:
        if not isinstance(name, str) or not isinstance(entry, dict):
            self.fail(f"'files' entry {name!r} must be a table with 'sha256' and 'bytes'")
        digest, size = entry.get("sha256"), entry.get("bytes")
        if not isinstance(digest, str) or not isinstance(size, int) or isinstance(size, bool) or size < 0:
            self.fail(f"'files' entry {name!r} must give a 'sha256' string and a 'bytes' count")
        return FileEntry(digest, size)

    def graph(self, name: str, graph, files: dict) -> Graph:
        if not isinstance(graph, dict):
            self.fail(f"graph {name!r} is not a table")
        if graph.get("file") not in files:
            self.fail(f"graph {name!r} names {graph.get('file')!r}, which has no checksum entry")
        k = graph.get("k")
        if k is not None and (not isinstance(k, int) or isinstance(k, bool) or k < 1):
            self.fail(f"graph {name!r} has k = {k!r}, not a positive integer")
        ports = {}
        for side in ("inputs", "outputs"):
            listed = graph.get(side)
            if not isinstance(listed, list) or not listed or not all(
                    isinstance(p, dict) and isinstance(p.get("name"), str) and isinstance(p.get("shape"), list) and len(p["shape"]) == 4
                    for p in listed):
                self.fail(f"graph {name!r}: '{side}' must list ports with a name and a 4-D shape")
            ports[side] = [Port(p["name"], list(p["shape"]), str(p.get("dtype", "float32")), str(p.get("meaning", ""))) for p in listed]
        if len({tuple(p.shape) for p in ports["outputs"]}) > 1:  # the runner places every output like the disparity
            self.fail(f"graph {name!r}: its outputs must all have the frame's size, as 'disp' does "
                      f"({', '.join(f'{p.name} {p.shape}' for p in ports['outputs'])})")
        report = {key: graph.get(key) for key in ("nodes_before", "nodes_after", "simplified", "simplify_error", "export_seconds", "cpu_layout")}
        return Graph(graph["file"], k, ports["inputs"], ports["outputs"], **report)

    def input(self, geometry) -> InputConvention:
        if not isinstance(geometry, dict) or not isinstance(geometry.get("padding_multiple"), int) or geometry["padding_multiple"] < 1:
            self.fail("'input' must give a positive integer 'padding_multiple'")
        known = {key: geometry[key] for key in InputConvention.__dataclass_fields__ if key in geometry}
        return InputConvention(**known)

    def session(self, entry, graphs: dict, files: dict) -> Session:
        if not (isinstance(entry, dict) and isinstance(entry.get("provider"), str) and isinstance(entry.get("precision"), str)):
            self.fail("'sessions' must list tables with a provider and a precision")
        label = f"session {entry['provider']} ({entry['precision']})"
        hint = entry.get("hint", entry["precision"])
        if not isinstance(hint, str):
            self.fail(f"{label}: 'hint' must be a string")
        mapped = entry.get("files") or {}
        if not isinstance(mapped, dict) or not all(name in graphs and file in files for name, file in mapped.items()):
            self.fail(f"{label}: 'files' must map graphs of the bundle to files with a checksum entry")
        accuracy = entry.get("accuracy") if isinstance(entry.get("accuracy"), dict) else {}
        median = entry.get("step_median_ms")
        runtime = entry.get("runtime", "")
        return Session(entry["provider"], entry["precision"], hint, dict(mapped), bool(entry.get("validated", True)), accuracy,
                       median if isinstance(median, (int, float)) and not isinstance(median, bool) else None,
                       runtime if isinstance(runtime, str) else "")


def _positive(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0 and value < float("inf")


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def inside(bundle: Path, name: str) -> Path:
    """The file `name` inside the bundle, refusing absolute paths, '..' and links that escape."""
    if not isinstance(name, str) or not name or os.path.isabs(name) or "\\" in name or ".." in Path(name).parts:
        raise BundleUnsafePathError(f"{bundle}: manifest names a file outside the bundle: {name!r}")
    path = bundle / name
    root = bundle.resolve()
    if root not in path.resolve().parents and path.resolve() != root:
        raise BundleUnsafePathError(f"{bundle}: {name!r} resolves outside the bundle ({path.resolve()})")
    return path


def load_manifest(bundle_dir: str | os.PathLike) -> Manifest:
    """Read and verify a bundle: the manifest's fields, every listed file inside the bundle, present, with its
    size and sha256. Raises a BundleError subclass naming the first problem."""
    bundle = Path(bundle_dir)
    manifest_path = bundle / MANIFEST
    if not bundle.is_dir():
        raise BundleMissingFileError(f"{bundle}: no such bundle directory")
    if not manifest_path.is_file():
        raise BundleMissingFileError(f"{bundle}: {MANIFEST} is missing; not a RecSM bundle")
    try:
        raw = json.loads(manifest_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise BundleSchemaError(f"{manifest_path}: not valid JSON ({error})") from error
    manifest = _Reader(manifest_path).manifest(raw)  # every field checked first, the files' entries included
    for name, expected in manifest.files.items():
        path = inside(bundle, name)
        if not path.is_file():
            raise BundleMissingFileError(f"{bundle}: {name} is listed in the manifest but missing")
        if path.stat().st_size != expected.bytes:
            raise BundleChecksumError(f"{bundle}: {name} has {path.stat().st_size} bytes, manifest says {expected.bytes}")
        if sha256_file(path) != expected.sha256:
            raise BundleChecksumError(f"{bundle}: {name} does not match its sha256 in the manifest (altered or corrupt)")
    return manifest
