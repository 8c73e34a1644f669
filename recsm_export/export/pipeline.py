"""The export chain, one direction: checkpoint -> torch -> ONNX -> simplify -> CPU layout ->
precision variants -> validate -> accuracy gate -> profile -> bundle.

Each stage is a function in its own module with plain inputs and a result object; this module
only runs them in order and assembles the manifest.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import platform
import time
from dataclasses import asdict, dataclass
from importlib import metadata as _metadata
from pathlib import Path

import torch

from recsm import CheckpointError, RecSM, RecSMConfig, load_checkpoint
from recsm.model.checkpoint import SHIPPED_CHECKPOINT
from recsm_export.errors import ExportError
from recsm_export.runtime.manifest import FileEntry, Graph, InputConvention, Manifest, Port, Session, schema_for_outputs, sha256_file
from recsm_export.runtime.providers import CPU, ProviderStatus, resolve, runtime_name
from recsm_export.runtime.runner_options import OptionError, option
from recsm_export.runtime.sessions import create_session

from . import bundle as bundle_io
from .budget.candidates import check_sizes, parse_size
from .budget.choice import BudgetChoice, choose_by_budget
from .cpu_layout import LayoutResult, align_for_blocked_layout
from .graphs import KEYFRAME_SPEC, GraphSpec, step_spec
from .precision.accuracy_gate import AccuracyFigures, gate_clips, measure
from .precision.accuracy_gate import verdict as accuracy_verdict
from .precision.quantize import CALIBRATION_SOURCES
from .precision.table import ACCURACY_MARGIN_POINTS, CONFIDENCE_MARGIN_AUSE
from .precision.table import spec as precision_spec
from .precision.variants import Candidate, Verdict, build_variant_graphs, candidates
from .profile import ProfileJob, ProfileReport, profile_graphs
from .simplify import SimplifyResult, simplify_graph
from .torch_to_onnx import ExportResult, export_graph
from .validate import GraphValidation, ValidationError, validate_graph, validation_clip

PROJECT_ROOT = Path(__file__).resolve().parents[2]
# The graphs need opset 13 or newer (Pad, Slice, DepthToSpace as written); torch's exporter stops at 20.
MIN_OPSET, MAX_OPSET = 13, 20


@dataclass
class ExportOptions:
    """Every option of recsm-export, written once: the command's options are generated from these fields
    (recsm_export/cli/config_options.py); check_options validates them against the checkpoint."""

    k: list[int] = option(None, "K per step graph: one value or a list such as 1,2,3", factory=lambda: [3])
    opset: int = option(17, "ONNX opset; the export fails if the file has another", min=MIN_OPSET, max=MAX_OPSET)
    checkpoint: Path | None = option(None, "weights (default: the shipped artifacts/recsm-lite.safetensors)")
    height: int = option(384, "graph height (a multiple of the preset's 16)", min=16)
    width: int = option(1248, "graph width (a multiple of the preset's 16)", min=16)
    dynamic: bool = option(False, "symbolic H and W instead of a static size", "--dynamic")
    out: Path = option(Path("bundle"), "bundle directory (replaced only by a complete, validated bundle)")
    providers: list[str] | None = option(None, "comma-separated providers to validate and profile besides the CPU provider "
                                                "(default: every usable one)")
    # Precision variants to build, validate, gate and time on every provider that offers them (precision/table.py).
    # One that fails validation or the accuracy gate is not listed in the bundle's sessions, with its figures.
    precisions: list[str] = option(None, "precision variants to build, validate, gate and time on every provider that offers "
                                          "them: fp32, bf16 (OpenVINO), int8 (QDQ graphs), fp16 (graphs for GPUs); one that fails "
                                          "is left out of the bundle with its figures", "--precision", factory=lambda: ["fp32"])
    gate_frames: int = option(10, "frames per synthetic clip of the accuracy gate (the Aloe clip has its protocol's 30)", min=2)
    # What the int8 variant's activation ranges are calibrated on (quantize.CALIBRATION_SOURCES); tests only.
    int8_calibration: str = option("generated", "", cli=False)
    aloe: Path | None = option(None, "folder with aloeL.jpg, aloeR.jpg, aloeGT.png for the accuracy gate (default: OpenCV's "
                                      "sample data where installed)")
    frames: int = option(10, "closed-loop validation length", min=1)
    atol: float = option(0.05, "px: max |onnx - torch| open loop; closed loop the p99 (p99.9 within 10x, every pixel within 40x)")
    simplify: bool = option(True, "simplify with onnxsim", "--simplify/--no-simplify")
    cpu_layout: bool = option(True, "the exact rewrites for ONNX Runtime's blocked CPU layout (cpu_layout.py)",
                               "--cpu-layout/--no-cpu-layout")
    profile: bool = option(True, "profile every graph on every usable provider", "--profile/--skip-profile")
    random_init: bool = option(False, "untrained weights of --preset (profiling only)", "--random-init")
    preset: str = option("lite", "preset for --random-init")
    profile_runs: int = option(10, "timed runs per graph and provider", min=1)
    threads: int = option(0, "intra-op threads for ONNX Runtime and torch (0: their defaults)", min=0)

    # Choosing the bundle by frame budget (budget/choice.py): --height x --width are then the frames' size.
    budget_ms: float | None = option(None, "frame budget in ms: time the candidate sizes (--budget-sizes) x K (--k) here on "
                                            "--height x --width frames scaled into them, and write the one most accurate on "
                                            "generated dev clips whose step fits; refused, writing nothing, when none fits")
    budget_sgbm: float | None = option(None, "the budget as a multiple of StereoSGBM's time on the same --height x --width frames, "
                                              "timed in the same rounds as the candidates (1: SGBM's speed); instead of "
                                              "--budget-ms, it holds while the machine's speed drifts")
    budget_sizes: list[str] | None = option(None, "graph sizes --budget-ms chooses among, e.g. 384x1248,256x832 (default: "
                                                   "--height x --width scaled by 1, 5/6, 2/3, 1/2, aspect kept)")
    budget_clips: int = option(4, "generated dev clips --budget-ms scores the candidates on, at --height x --width", min=1)
    budget_frames: int = option(6, "frames per dev clip of --budget-ms (D1 over frames 1..N-1)", min=2)
    budget_rounds: int = option(3, "interleaved timing rounds of --budget-ms", min=1)
    texture_bank: Path | None = option(None, "texture bank (DIR/bank.json) for --budget-ms's flying dev clips seen through a "
                                              "camera rig (default: road dev clips, no bank needed)")

    def __post_init__(self) -> None:
        """What the options alone decide (an OptionError naming the field: recsm-export's usage error); what needs the
        checkpoint (its SCS count, its size multiple) is `check_options`'."""
        if self.random_init and self.checkpoint:
            raise OptionError("checkpoint", "--random-init and --checkpoint exclude each other")
        if not self.k or min(self.k) < 1:
            raise OptionError("k", f"--k values must be >= 1, got {self.k}")
        if not MIN_OPSET <= self.opset <= MAX_OPSET:
            raise OptionError("opset", f"--opset {self.opset}: the exporter writes opsets {MIN_OPSET}..{MAX_OPSET}")
        if self.frames < 1:
            raise OptionError("frames", f"--frames must be >= 1, got {self.frames}")
        if not self.atol > 0:
            raise OptionError("atol", f"--atol must be > 0 px, got {self.atol}")
        if not self.precisions:
            raise OptionError("precisions", "name at least one precision variant, e.g. fp32")
        for name in self.precisions:
            try:
                precision_spec(name)
            except ValueError as error:  # naming the known ones
                raise OptionError("precisions", str(error)) from None
        if self.gate_frames < 2:
            raise OptionError("gate_frames", f"--gate-frames must be >= 2 (a keyframe and a step), got {self.gate_frames}")
        if self.int8_calibration not in CALIBRATION_SOURCES:
            raise OptionError("int8_calibration", f"int8_calibration must be one of {', '.join(CALIBRATION_SOURCES)}, got "
                              f"{self.int8_calibration!r}")
        if self.preset not in RecSMConfig.preset_names():
            raise OptionError("preset", f"unknown preset {self.preset!r}; choose one of {', '.join(RecSMConfig.preset_names())}")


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
    manifest: Manifest


def load_model(options: ExportOptions) -> tuple[RecSM, dict]:
    """-> (model in eval mode, provenance of its weights)."""
    if options.random_init:
        torch.manual_seed(0)
        model = RecSM(RecSMConfig.preset(options.preset)).eval()
        return model, {"weights": "UNTRAINED (random init, --random-init): for profiling only, outputs are meaningless",
                       "trained": False, "checkpoint": None}
    path = Path(options.checkpoint) if options.checkpoint else SHIPPED_CHECKPOINT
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
    """What the checkpoint decides of the options (ExportOptions checked the rest where it was made)."""
    too_deep = [k for k in options.k if k > cfg.num_scs]
    if too_deep:
        raise ValueError(f"--k {too_deep[0]}: this checkpoint has {cfg.num_scs} SCS blocks, so K must be 1..{cfg.num_scs}")
    m = cfg.size_multiple
    if options.height % m or options.width % m or options.height <= 0 or options.width <= 0:
        raise ValueError(f"--height/--width {options.height}x{options.width} must be positive multiples of {m} for preset {cfg.preset!r}")
    if options.budget_ms is not None or options.budget_sgbm is not None:
        check_budget_options(options, m)


def check_budget_options(options: ExportOptions, multiple: int) -> None:
    if options.budget_ms is not None and options.budget_sgbm is not None:
        raise ValueError("--budget-ms and --budget-sgbm exclude each other: give the budget once")
    budget = options.budget_ms if options.budget_ms is not None else options.budget_sgbm
    if not (math.isfinite(budget) and budget > 0):
        flag = "--budget-ms" if options.budget_ms is not None else "--budget-sgbm"
        raise ValueError(f"{flag} must be a positive number, got {budget}")
    if options.dynamic:
        raise ValueError("--budget-ms chooses a static graph size: it excludes --dynamic")
    if options.budget_sizes is not None:
        if not options.budget_sizes:
            raise ValueError("--budget-sizes needs at least one HEIGHTxWIDTH")
        check_sizes([parse_size(s) for s in options.budget_sizes], options.height, options.width, multiple)
    if options.budget_clips < 1 or options.budget_frames < 2 or options.budget_rounds < 1:
        raise ValueError("--budget-clips and --budget-rounds must be >= 1, --budget-frames >= 2")
    if options.texture_bank is not None and not (Path(options.texture_bank) / "bank.json").is_file():
        raise FileNotFoundError(f"--texture-bank {options.texture_bank}: no bank.json there")


def graph_metadata(cfg: RecSMConfig, spec: GraphSpec, provenance: dict, options: ExportOptions) -> dict[str, str]:
    return {
        "recsm.graph": ("keyframe (left, right)" if spec.is_keyframe else f"step K={spec.k} (left, right, prev_disp)") + " -> " + ", ".join(spec.output_names),
        "recsm.preset": cfg.preset,
        "recsm.k": "" if spec.is_keyframe else str(spec.k),
        "recsm.residual_ranges": str([list(cfg.range_for(i)) for i in range(spec.k or cfg.num_scs)]),
        "recsm.max_disparity": str(cfg.max_disparity),
        "recsm.input": "left/right: RGB float32 0..255 NCHW (normalised inside); prev_disp: pixels"
                       + (", the previous step's state output" if spec.separate_state else ""),
        "recsm.output": "disp: left-view disparity, pixels" + ("; state: the next step's prev_disp, pixels" if spec.separate_state else "")
                        + ("; confidence: P(disp within KITTI's rule), 0..1" if spec.confidence else ""),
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


class ExportInputError(ExportError, ValueError):
    """The options, the checkpoint or the destination are not ones an export can start from."""


def export_bundle(options: ExportOptions, log=print) -> ExportReport:
    """The whole chain; raises an ExportError (nothing written, an existing bundle untouched) when it cannot finish."""
    started = time.perf_counter()
    try:
        model, provenance = load_model(options)
        check_options(options, model.cfg)
        providers: list[ProviderStatus] = resolve(options.providers)
        # The CPU provider's fp32 graphs must pass (a failure refuses the bundle); every other candidate
        # that fails validation or the accuracy gate only stays out of the bundle's sessions.
        tried = candidates(options.precisions, providers)
    except (CheckpointError, FileNotFoundError, ValueError) as error:
        raise ExportInputError(str(error)) from error
    cfg = model.cfg
    budget = None
    if options.budget_ms is not None or options.budget_sgbm is not None:  # the candidates measured here; the bundle is the chosen one, exported in full
        bundle_io.recover_leftovers(Path(options.out), log)
        bundle_io.check_destination(Path(options.out))  # before minutes of measuring
        budget = choose_by_budget(model, options, [p.name for p in providers if p.available], log)
        options = dataclasses.replace(options, height=budget.chosen.candidate.height, width=budget.chosen.candidate.width,
                                      k=[budget.chosen.candidate.k])
    specs = [spec.for_model(model) for spec in [step_spec(k) for k in sorted(set(options.k))] + [KEYFRAME_SPEC]]
    step_specs = [s for s in specs if not s.is_keyframe]
    bundle_io.recover_leftovers(Path(options.out), log)
    bundle_io.check_destination(Path(options.out))
    with bundle_io.staging_directory(Path(options.out)) as staging:
        built = [build_graph(model, spec, staging, options, provenance, log) for spec in specs]
        reduced = {c.precision.name for c in tried if c.precision.graphs != "fp32"}
        variant_builds = build_variant_graphs(reduced, step_specs, staging, options.height, options.width, options.int8_calibration, log)
        verdicts = {c.key: Verdict(c) for c in tried}
        validations = validate_candidates(model, specs, tried, verdicts, staging, options, cfg.size_multiple, log)
        gate_notes = gate_candidates(specs, tried, verdicts, staging, options, cfg.size_multiple, log)
        accepted = [c for c in tried if verdicts[c.key].accepted]
        kept_files = {c.file(s) for c in accepted for s in step_specs}
        for name in sorted({c.file(s) for c in tried for s in step_specs} - kept_files):
            (staging / name).unlink(missing_ok=True)  # a variant no candidate kept leaves no file behind
        profile = None
        if options.profile:
            log("profile " + ", ".join(c.key for c in accepted))
            jobs = [ProfileJob(spec, staging / c.file(spec), c.settings(options.threads), c.precision.name) for c in accepted for spec in specs]
            profile = profile_graphs(model, jobs, providers, options.height, options.width, runs=options.profile_runs, threads=options.threads)
        sessions = validated_sessions(accepted, specs, verdicts, profile, step_spec(max(options.k)))
        variants = variant_table(tried, verdicts, variant_builds, gate_notes)
        bundle_io.write_json(staging / "validation.json", {"atol": options.atol, "frames": options.frames,
                                                           "graphs": [v.to_dict() for v in validations]})
        bundle_io.write_json(staging / "profile.json", profile.to_dict() if profile else {"skipped": True})
        names = [s.file for s in specs] + sorted(kept_files - {s.file for s in specs}) + ["validation.json", "profile.json"] + bundle_io.write_runner(staging)
        files = bundle_io.file_table(staging, names)
        manifest = build_manifest(options, cfg, provenance, built, validations, profile, sessions, variants, files, budget)
        (staging / "README.md").write_text(bundle_io.bundle_readme(manifest))
        files.update(bundle_io.file_table(staging, ["README.md"]))
        manifest = dataclasses.replace(manifest, files={name: FileEntry(**entry) for name, entry in files.items()})
        bundle_io.write_json(staging / "manifest.json", manifest.to_dict())
        destination = bundle_io.commit(staging, Path(options.out))
    bundle_io.load(destination)  # what we wrote must verify
    return ExportReport(destination, built, validations, profile, time.perf_counter() - started, manifest)


def validate_candidates(model: RecSM, specs: list[GraphSpec], tried: list[Candidate], verdicts: dict[str, Verdict], staging: Path,
                        options: ExportOptions, multiple: int, log) -> list[GraphValidation]:
    """Numerical validation of every candidate's graphs against torch fp32; raises ValidationError
    when the CPU provider's fp32 graphs fail, records any other failure in its verdict."""
    validations = []
    for height, width in validation_sizes(options, multiple):
        clip = validation_clip(height, width, options.frames + 1)
        for candidate in tried:
            verdict = verdicts[candidate.key]
            for spec in specs:
                if verdict.error:
                    break
                log(f"validate {candidate.file(spec)} at {height}x{width} on {candidate.key} "
                    f"({'open loop' if spec.is_keyframe else f'open + closed loop, {options.frames} frames'})")
                try:
                    validation = validate_graph(model, spec, staging / candidate.file(spec), clip, options.atol,
                                                candidate.settings(options.threads), candidate.precision.name, candidate.precision.p99_px)
                except Exception as error:  # a session that cannot be made or run refuses this candidate only
                    if candidate.is_reference:
                        raise
                    verdict.error = f"{candidate.file(spec)} on {candidate.key}: {error}"
                    log(f"  {verdict.error}: stays out of the bundle's sessions")
                    break
                validations.append(validation)
                failure = validation.first_failure()
                if failure and candidate.is_reference:
                    raise ValidationError(f"validation failed: {failure}; no bundle written")
                if failure and not verdict.validation_failure:
                    verdict.validation_failure = failure
                    log(f"  {failure}: {candidate.key} stays out of the bundle's sessions")
    return validations


def gate_candidates(specs: list[GraphSpec], tried: list[Candidate], verdicts: dict[str, Verdict], staging: Path,
                    options: ExportOptions, multiple: int, log) -> list[str]:
    """The accuracy gate: closed-loop D1 of every candidate's step graphs against the CPU fp32 graphs'
    on the same frames. Run on candidates that failed validation too, so a refusal shows its figures."""
    clips = gate_clips(options.height, options.width, options.gate_frames, options.aloe)
    for note in clips.notes:
        log(f"  {note}")
    keyframe_spec = next(s for s in specs if s.is_keyframe)
    reference: dict[str, AccuracyFigures] = {}
    for candidate in tried:
        verdict = verdicts[candidate.key]
        if verdict.error:
            continue
        settings = candidate.settings(options.threads)
        failures, keyframe = [], None
        for spec in (s for s in specs if not s.is_keyframe):
            log(f"accuracy gate: {candidate.file(spec)} on {candidate.key}")
            try:
                keyframe = keyframe or create_session(staging / candidate.file(keyframe_spec), settings)
                step = create_session(staging / candidate.file(spec), settings)
                figures = measure(keyframe, step, clips, options.height, options.width, multiple)
            except Exception as error:  # as in validation: only the reference must run
                if candidate.is_reference:
                    raise
                verdict.error = f"{candidate.file(spec)} on {candidate.key}: {error}"
                break
            verdict.accuracy[candidate.file(spec)] = figures.to_dict()
            if candidate.is_reference:
                reference[spec.file] = figures
                continue
            refusal = accuracy_verdict(figures, reference[spec.file])
            if refusal:
                failures.append(f"{candidate.file(spec)}: {refusal}")
        if failures:
            verdict.gate_failure = "accuracy gate: " + "; ".join(failures)
            log(f"  {verdict.gate_failure}: {candidate.key} stays out of the bundle's sessions")
    return clips.notes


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


def validated_sessions(accepted: list[Candidate], specs: list[GraphSpec], verdicts: dict[str, Verdict],
                       profile: ProfileReport | None, timed: GraphSpec) -> list[Session]:
    """The candidates that passed validation and the gate, fastest first by the profiled step graph
    `timed` (unprofiled ones after, in the order tried, the CPU fp32 reference first): what the runner
    picks from. Each names the provider, the variant, the compute precision to ask for and its files."""
    rows = []
    for candidate in accepted:
        timings = [g.onnxruntime.median_ms for g in (profile.graphs if profile else [])
                   if (g.provider, g.precision, g.file) == (candidate.provider, candidate.precision.name, candidate.file(timed))]
        rows.append(Session(candidate.provider, candidate.precision.name, candidate.precision.hint_on(candidate.provider),
                            {spec.name: candidate.file(spec) for spec in specs}, True, verdicts[candidate.key].accuracy,
                            round(timings[0], 2) if timings else None, runtime_name(candidate.provider)))
    return sorted(rows, key=lambda r: (r.step_median_ms is None, r.step_median_ms or 0.0))


def variant_table(tried: list[Candidate], verdicts: dict[str, Verdict], builds: dict[str, object], notes: list[str]) -> dict:
    """Every candidate the export tried, accepted or refused, with why and the figures."""
    return {
        "accuracy_margin_points": ACCURACY_MARGIN_POINTS, "confidence_margin_ause": CONFIDENCE_MARGIN_AUSE,
        "gate_notes": notes,
        "built": {name: asdict(result) for name, result in builds.items()},
        "candidates": [{"provider": c.provider, "precision": c.precision.name, "hint": c.precision.hint_on(c.provider),
                        "runtime": runtime_name(c.provider),
                        "accepted": verdicts[c.key].accepted, "refused_because": verdicts[c.key].reason,
                        "accuracy": verdicts[c.key].accuracy} for c in tried],
    }


def _version(package: str) -> str:
    try:
        return _metadata.version(package)
    except _metadata.PackageNotFoundError:
        return "not installed"


def build_manifest(options: ExportOptions, cfg: RecSMConfig, provenance: dict, built: list[BuiltGraph],
                   validations: list[GraphValidation], profile: ProfileReport | None, sessions: list[Session], variants: dict,
                   files: dict, budget: BudgetChoice | None = None) -> Manifest:
    graphs = {}
    for graph in built:
        spec, simplified = graph.spec, graph.simplified
        io = spec.io_description("height" if options.dynamic else options.height, "width" if options.dynamic else options.width)
        graphs[spec.name] = Graph(spec.file, spec.k, [Port(**p) for p in io["inputs"]], [Port(**p) for p in io["outputs"]],
                                  nodes_before=simplified.nodes_before, nodes_after=simplified.nodes_after,
                                  simplified=simplified.simplified, simplify_error=simplified.error,
                                  export_seconds=round(graph.exported.seconds, 2),
                                  cpu_layout=graph.layout.to_dict() if graph.layout else "skipped (--no-cpu-layout)")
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
    return Manifest(
        # 1 where the graphs have one output: runners that read only 1 then still open the bundle.
        schema_version=max(schema_for_outputs(tuple(p.name for p in g.outputs)) for g in graphs.values()),
        # What to load.
        opset=options.opset,
        graphs=graphs,
        init_graph=KEYFRAME_SPEC.name,
        files={name: FileEntry(**entry) for name, entry in files.items()},
        # How to preprocess.
        input=InputConvention(height=None if options.dynamic else options.height, width=None if options.dynamic else options.width,
                              dynamic=options.dynamic, padding_multiple=cfg.size_multiple),
        # What it is.
        model={"preset": cfg.preset, "num_scs": cfg.num_scs, "k": sorted(set(options.k)),
                  "residual_ranges": [list(cfg.range_for(i)) for i in range(max(options.k))],
                  "max_disparity": cfg.max_disparity, "weights": provenance["weights"], "trained": provenance["trained"],
                  "config": cfg.to_dict()},
        validation={"atol_px": options.atol, "frames": options.frames, "passed": all(v.passed for v in validations if v.provider == CPU),
                       "graphs": per_graph, "sessions": per_session},
        profile=profile_summary,
        # Where it came from.
        provenance={
            "checkpoint": provenance["checkpoint"],
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "versions": {"recsm-deploy": _version("recsm-deploy"), "torch": torch.__version__, "onnx": _version("onnx"),
                         "onnxruntime": _version("onnxruntime"), "onnxsim": _version("onnxsim"), "python": platform.python_version()},
            "options": {k: (_portable(v) if isinstance(v, Path) else v) for k, v in asdict(options).items()},
        },
        sessions=sessions,
        variants=variants,
        budget=budget.to_dict() if budget is not None else {},
    )
