"""The export chain, one direction: checkpoint -> torch -> ONNX -> simplify -> CPU layout -> validate -> profile -> bundle.

Each stage is a function in its own module with plain inputs and a result object; this module
only runs them in order and assembles the manifest.
"""

from __future__ import annotations

import datetime as _dt
import platform
import time
from dataclasses import asdict, dataclass, field
from importlib import metadata as _metadata
from pathlib import Path

import torch

from recsm import RecSM, RecSMConfig, load_checkpoint

from . import bundle as bundle_io
from .cpu_layout import LayoutResult, align_for_blocked_layout
from .export import ExportResult, export_graph
from .graphs import KEYFRAME_SPEC, GraphSpec, step_spec
from .profile import ProfileReport, profile_graphs
from .providers import CPU, ProviderStatus, SessionSettings, resolve
from .providers import spec as provider_spec
from .runtime import sha256_file
from .simplify import SimplifyResult, simplify_graph
from .validate import GraphValidation, ValidationError, validate_graph, validation_clip

PROJECT_ROOT = Path(__file__).resolve().parents[1]
# The graphs need opset 13 or newer (Pad, Slice, DepthToSpace as written); torch's exporter stops at 20.
MIN_OPSET, MAX_OPSET = 13, 20
DEFAULT_CHECKPOINT = PROJECT_ROOT / "artifacts" / "recsm-lite.safetensors"


@dataclass
class ExportOptions:
    k: list[int] = field(default_factory=lambda: [3])
    opset: int = 17
    checkpoint: Path | None = None  # None: the shipped checkpoint
    height: int = 384
    width: int = 1248
    dynamic: bool = False
    out: Path = Path("bundle")
    providers: list[str] | None = None  # None: every available one
    # Compute precisions to validate and time each provider at, where it offers them (providers.PROVIDERS):
    # the graphs stay fp32; OpenVINO computes in bf16 or fp16 when asked. A session that fails validation is not listed.
    precisions: list[str] = field(default_factory=lambda: ["fp32"])
    frames: int = 10
    atol: float = 0.05  # px: max abs difference open loop; closed loop bounds derive from it (see validate.py)
    simplify: bool = True
    cpu_layout: bool = True  # exact rewrites for ONNX Runtime's blocked CPU layout (cpu_layout.py)
    profile: bool = True
    random_init: bool = False
    preset: str = "lite"
    profile_runs: int = 10
    threads: int = 0


@dataclass
class BuiltGraph:
    """One graph of the bundle as built: exported, simplified, rewritten for the CPU layout."""
    spec: GraphSpec
    exported: ExportResult
    simplified: SimplifyResult
    layout: LayoutResult | None  # None: --no-cpu-layout


@dataclass
class ExportReport:
    bundle: Path
    graphs: list[BuiltGraph]
    validations: list[GraphValidation]
    profile: ProfileReport | None
    seconds: float
    manifest: dict


def load_model(options: ExportOptions) -> tuple[RecSM, dict]:
    """-> (model in eval mode, provenance of its weights)."""
    if options.random_init:
        torch.manual_seed(0)
        model = RecSM(RecSMConfig.preset(options.preset)).eval()
        return model, {"weights": "UNTRAINED (random init, --random-init): for profiling only, outputs are meaningless",
                       "trained": False, "checkpoint": None}
    path = Path(options.checkpoint) if options.checkpoint else DEFAULT_CHECKPOINT
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} not found; pass --checkpoint PATH (or --random-init to profile an untrained preset)")
    model = load_checkpoint(path)
    return model, {"weights": f"trained checkpoint {path.name}", "trained": True,
                   "checkpoint": {"file": _portable(path), "sha256": sha256_file(path), "bytes": path.stat().st_size}}


def _portable(path: Path) -> str:
    """A path inside the project as relative to it: a report committed from one machine names no other's folders."""
    try:
        return Path(path).resolve().relative_to(PROJECT_ROOT).as_posix()
    except ValueError:
        return str(path)


def check_options(options: ExportOptions, cfg: RecSMConfig) -> None:
    if not options.k:
        raise ValueError("--k needs at least one value")
    too_deep = [k for k in options.k if k > cfg.num_scs or k < 1]
    if too_deep:
        raise ValueError(f"--k {too_deep[0]}: this checkpoint has {cfg.num_scs} SCS blocks, so K must be 1..{cfg.num_scs}")
    m = cfg.size_multiple
    if options.height % m or options.width % m or options.height <= 0 or options.width <= 0:
        raise ValueError(f"--height/--width {options.height}x{options.width} must be positive multiples of {m} for preset {cfg.preset!r}")
    if not MIN_OPSET <= options.opset <= MAX_OPSET:
        raise ValueError(f"--opset {options.opset}: the exporter writes opsets {MIN_OPSET}..{MAX_OPSET}")
    if options.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {options.frames}")
    if options.atol <= 0:
        raise ValueError(f"--atol must be > 0, got {options.atol}")


def graph_metadata(cfg: RecSMConfig, spec: GraphSpec, provenance: dict, options: ExportOptions) -> dict[str, str]:
    return {
        "recsm.graph": "keyframe (left, right) -> disp" if spec.is_keyframe else f"step K={spec.k} (left, right, prev_disp) -> disp",
        "recsm.preset": cfg.preset,
        "recsm.k": "" if spec.is_keyframe else str(spec.k),
        "recsm.residual_ranges": str([list(cfg.range_for(i)) for i in range(spec.k or cfg.num_scs)]),
        "recsm.max_disparity": str(cfg.max_disparity),
        "recsm.input": "left/right: RGB float32 0..255 NCHW (normalised inside); prev_disp: pixels",
        "recsm.output": "disp: left-view disparity, pixels",
        "recsm.weights": provenance["weights"],
        "recsm.size": "dynamic" if options.dynamic else f"{options.height}x{options.width}",
    }


def validation_sizes(options: ExportOptions, multiple: int) -> list[tuple[int, int]]:
    if not options.dynamic:
        return [(options.height, options.width)]
    # Symbolic H, W must work beyond the export size: check the export size and a different one.
    other = (max(multiple, options.height - multiple), options.width + multiple)
    return [(options.height, options.width), other]


def export_unvalidated(model: RecSM, spec: GraphSpec, path: Path, height: int, width: int, opset: int = 17) -> Path:
    """One graph as a bundle ships it (export -> simplify -> CPU layout), without validation or a
    bundle: what the benchmarks and the profiler time."""
    export_graph(model, spec, path, opset, height, width)
    simplify_graph(path)
    align_for_blocked_layout(path)
    return path


def export_bundle(options: ExportOptions, log=print) -> ExportReport:
    started = time.perf_counter()
    model, provenance = load_model(options)
    cfg = model.cfg
    check_options(options, cfg)
    specs = [step_spec(k) for k in sorted(set(options.k))] + [KEYFRAME_SPEC]
    bundle_io.recover_leftovers(Path(options.out), log)
    bundle_io.check_destination(Path(options.out))
    providers: list[ProviderStatus] = resolve(options.providers)
    # The CPU provider validates every graph (a failure there refuses the bundle); every other usable
    # provider asked for is validated too, and a failure there only keeps it out of the bundle's sessions.
    session_settings = [SessionSettings(CPU)] + [SessionSettings(p.name, precision) for p in providers if p.available
                                                 for precision in options.precisions
                                                 if precision in provider_spec(p.name).precisions and (p.name, precision) != (CPU, "fp32")]
    with bundle_io.staging_directory(Path(options.out)) as staging:
        built, validations = [build_graph(model, spec, staging, options, provenance, log) for spec in specs], []
        for height, width in validation_sizes(options, cfg.size_multiple):
            clip = validation_clip(height, width, options.frames + 1)
            for settings in session_settings:
                for spec in specs:
                    log(f"validate {spec.file} at {height}x{width} on {settings.provider} "
                        f"({'open loop' if spec.is_keyframe else f'open + closed loop, {options.frames} frames'})")
                    validation = validate_graph(model, spec, staging / spec.file, clip, options.atol, settings)
                    validations.append(validation)
                    failure = validation.first_failure()
                    if failure and settings.provider == CPU:
                        raise ValidationError(f"validation failed: {failure}; no bundle written")
                    if failure:
                        log(f"  {failure}: {settings.provider} stays out of the bundle's sessions")
        profile = None
        if options.profile:
            log("profile " + ", ".join(p.name for p in providers if p.available))
            per_provider: dict[str, list[str]] = {}
            for settings in session_settings:
                per_provider.setdefault(settings.provider, []).append(settings.precision)
            profile = profile_graphs(model, [(s, staging / s.file) for s in specs], providers, options.height, options.width,
                                     runs=options.profile_runs, threads=options.threads, precisions=per_provider)
        manifest = build_manifest(options, cfg, provenance, built, validations, profile)
        manifest["sessions"] = validated_sessions(session_settings, validations, profile, f"recsm_k{max(options.k)}.onnx")
        bundle_io.write_json(staging / "validation.json", {"atol": options.atol, "frames": options.frames,
                                                           "graphs": [v.to_dict() for v in validations]})
        bundle_io.write_json(staging / "profile.json", profile.to_dict() if profile else {"skipped": True})
        names = [s.file for s in specs] + ["validation.json", "profile.json"] + bundle_io.write_runner(staging)
        manifest["files"] = bundle_io.file_table(staging, names)
        (staging / "README.md").write_text(bundle_io.bundle_readme(manifest))
        manifest["files"].update(bundle_io.file_table(staging, ["README.md"]))
        bundle_io.write_json(staging / "manifest.json", manifest)
        destination = bundle_io.commit(staging, Path(options.out))
    bundle_io.load(destination)  # what we wrote must verify
    return ExportReport(destination, built, validations, profile, time.perf_counter() - started, manifest)


def build_graph(model: RecSM, spec: GraphSpec, staging: Path, options: ExportOptions, provenance: dict, log) -> BuiltGraph:
    """Export one graph into `staging`, simplify it and rewrite it for the CPU layout, as the options say."""
    log(f"export {spec.file} (opset {options.opset}{', dynamic H, W' if options.dynamic else ''})")
    exported = export_graph(model, spec, staging / spec.file, options.opset, options.height, options.width,
                            options.dynamic, graph_metadata(model.cfg, spec, provenance, options))
    if options.simplify:
        simplified = simplify_graph(staging / spec.file)
        if not simplified.simplified:
            log(f"  onnxsim failed on {spec.file}; keeping the unsimplified graph ({simplified.error})")
    else:
        simplified = SimplifyResult(spec.file, False, exported.nodes, exported.nodes, 0.0, "skipped (--no-simplify)")
    layout = None
    if options.cpu_layout:
        layout = align_for_blocked_layout(staging / spec.file)
        if layout.error:
            log(f"  CPU layout rewrite failed on {spec.file}; keeping the graph as it was ({layout.error})")
    return BuiltGraph(spec, exported, simplified, layout)


def validated_sessions(candidates: list[SessionSettings], validations: list[GraphValidation], profile: ProfileReport | None,
                       timed_file: str) -> list[dict]:
    """The (provider, precision) pairs every graph passed validation on, fastest first by the
    profiled step graph `timed_file` (unprofiled ones after, the CPU provider first): what the
    runner picks from."""
    rows = []
    for settings in candidates:
        own = [v for v in validations if v.provider == settings.provider and v.precision == settings.precision]
        if not own or not all(v.passed for v in own):
            continue
        timings = [g.onnxruntime.median_ms for g in (profile.graphs if profile else [])
                   if (g.provider, g.precision, g.file) == (settings.provider, settings.precision, timed_file)]
        rows.append({"provider": settings.provider, "precision": settings.precision, "validated": True,
                     "step_median_ms": round(timings[0], 2) if timings else None})
    return sorted(rows, key=lambda r: (r["step_median_ms"] is None, r["step_median_ms"] or 0.0))


def _version(package: str) -> str:
    try:
        return _metadata.version(package)
    except _metadata.PackageNotFoundError:
        return "not installed"


def build_manifest(options: ExportOptions, cfg: RecSMConfig, provenance: dict, built: list[BuiltGraph],
                   validations: list[GraphValidation], profile: ProfileReport | None) -> dict:
    graphs = {}
    for graph in built:
        spec, simplified = graph.spec, graph.simplified
        io = spec.io_description("height" if options.dynamic else options.height, "width" if options.dynamic else options.width)
        graphs[spec.name] = {"file": spec.file, "k": spec.k, **io, "nodes_before": simplified.nodes_before,
                             "nodes_after": simplified.nodes_after, "simplified": simplified.simplified,
                             "simplify_error": simplified.error, "export_seconds": round(graph.exported.seconds, 2),
                             "cpu_layout": graph.layout.to_dict() if graph.layout else "skipped (--no-cpu-layout)"}
    per_graph, per_session = {}, {}
    for v in validations:
        key = f"{v.provider} ({v.precision})"
        per_session[key] = per_session.get(key, True) and v.passed
        if v.provider != CPU:
            continue  # the per-graph figures are the CPU provider's, which every bundle passed
        row = per_graph.setdefault(v.file, {"passed": True, "worst_max_abs_px": 0.0, "closed_loop_final_max_abs_px": None})
        row["passed"] &= v.passed
        row["worst_max_abs_px"] = max(row["worst_max_abs_px"], v.worst_max_abs)
        if v.closed_loop:
            row["closed_loop_final_max_abs_px"] = v.closed_loop[-1].max_abs
    profile_summary = None
    if profile is not None:
        profile_summary = {
            "providers": {p.name: ("available" if p.available else f"absent: {p.reason}") for p in profile.providers},
            "graphs": [{"file": g.file, "provider": g.provider, "precision": g.precision, "median_ms": round(g.onnxruntime.median_ms, 2),
                        "fps": round(g.onnxruntime.fps, 2), "torch_eager_median_ms": round(g.torch_eager.median_ms, 2),
                        "torch_over_onnxruntime": round(g.torch_over_onnxruntime, 3)} for g in profile.graphs],
        }
    return {
        "schema_version": bundle_io.SCHEMA_VERSION,
        # What to load.
        "opset": options.opset,
        "graphs": graphs,
        "init_graph": KEYFRAME_SPEC.name,
        # How to preprocess.
        "input": {"color": "RGB", "range": [0, 255], "dtype": "float32", "layout": "NCHW", "normalised_inside": True,
                  "height": None if options.dynamic else options.height, "width": None if options.dynamic else options.width,
                  "dynamic": options.dynamic, "padding_multiple": cfg.size_multiple, "padding": "replicate, bottom/right"},
        # What it is.
        "model": {"preset": cfg.preset, "num_scs": cfg.num_scs, "k": sorted(set(options.k)),
                  "residual_ranges": [list(cfg.range_for(i)) for i in range(max(options.k))],
                  "max_disparity": cfg.max_disparity, "weights": provenance["weights"], "trained": provenance["trained"],
                  "config": cfg.to_dict()},
        "validation": {"atol_px": options.atol, "frames": options.frames, "passed": all(v.passed for v in validations if v.provider == CPU),
                       "graphs": per_graph, "sessions": per_session},
        "profile": profile_summary,
        # Where it came from.
        "provenance": {
            "checkpoint": provenance["checkpoint"],
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "versions": {"recsm-deploy": _version("recsm-deploy"), "torch": torch.__version__, "onnx": _version("onnx"),
                         "onnxruntime": _version("onnxruntime"), "onnxsim": _version("onnxsim"), "python": platform.python_version()},
            "options": {k: (_portable(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()},
        },
    }
