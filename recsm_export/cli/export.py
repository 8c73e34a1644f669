"""recsm-export: RecSM -> per-K ONNX step graphs + keyframe graph, simplified, validated against
torch (open and closed loop), profiled, and written as a self-contained bundle."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from recsm.model.checkpoint import SHIPPED_CHECKPOINT
from recsm.model.config import RecSMConfig
from recsm_export.errors import ExportError
from recsm_export.export.pipeline import MAX_OPSET, MIN_OPSET, ExportOptions, ExportReport, export_bundle
from recsm_export.export.precision.table import spec as precision_spec
from recsm_export.runtime.providers import short_name

from .arguments import comma_list

app = typer.Typer(add_completion=False, help=__doc__)
console = Console(stderr=True, soft_wrap=True)  # an error stays on one line, whatever the terminal width
DEFAULTS = ExportOptions()  # the options' defaults live in ExportOptions only


def parse_k(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"--k takes an integer or a comma-separated list such as 1,2,3, got {text!r}")
    if not values or min(values) < 1:
        raise typer.BadParameter(f"--k values must be >= 1, got {text!r}")
    return values


def summary_tables(report: ExportReport) -> list[Table]:
    graphs = Table(title=f"bundle {report.bundle} ({report.seconds:.1f} s)")
    for column in ("graph", "nodes before", "after", "simplified", "worst |onnx - torch| px", "closed loop, last frame px", "MB"):
        graphs.add_column(column, justify="right")
    manifest = report.manifest
    for g in manifest.graphs.values():
        v = manifest.validation["graphs"][g.file]
        closed = v["closed_loop_final_max_abs_px"]
        graphs.add_row(g.file, str(g.nodes_before), str(g.nodes_after), "yes" if g.simplified else "NO",
                       f"{v['worst_max_abs_px']:.2e}", "-" if closed is None else f"{closed:.2e}",
                       f"{manifest.files[g.file].bytes / 1e6:.2f}")
    tables = [graphs]
    if report.profile is not None:
        timing = Table(title="profile (median of timed runs)")
        for column in ("graph", "provider", "threads", "ms", "p90 ms", "fps", "torch eager ms", "torch / ORT"):
            timing.add_column(column, justify="right")
        for g in report.profile.graphs:
            timing.add_row(g.file, f"{short_name(g.provider)} {g.precision}", str(g.threads), f"{g.onnxruntime.median_ms:.1f}",
                           f"{g.onnxruntime.p90_ms:.1f}", f"{g.onnxruntime.fps:.2f}", f"{g.torch_eager.median_ms:.1f}",
                           f"{g.torch_over_onnxruntime:.2f}")
        tables.append(timing)
        for p in report.profile.providers:
            if not p.available:
                console.print(f"provider {p.name}: absent ({p.reason})")
    sessions = Table(title="precision variants: the sessions the runner may use (fastest first), then those refused")
    for column in ("provider", "precision", "step ms", "gate D1 % synthetic / Aloe (largest K)", "why refused"):
        sessions.add_column(column)

    def gate_figures(accuracy: dict) -> str:
        if not accuracy:
            return "-"
        largest = accuracy[sorted(accuracy)[-1]]
        aloe = largest["aloe_d1_percent"]
        return f"{largest['synthetic_d1_percent']:.2f} / {'-' if aloe is None else f'{aloe:.2f}'}"

    for entry in manifest.sessions:
        ms = entry.step_median_ms
        sessions.add_row(short_name(entry.provider), entry.precision, "-" if ms is None else f"{ms:.1f}", gate_figures(entry.accuracy), "")
    for row in manifest.variants["candidates"]:
        if not row["accepted"]:
            sessions.add_row(short_name(row["provider"]), row["precision"], "-", gate_figures(row["accuracy"]), f"REFUSED: {row['refused_because']}")
    tables.append(sessions)
    return tables


@app.command()
def run(
    k: str = typer.Option(",".join(map(str, DEFAULTS.k)), help="K per step graph: one value or a list such as 1,2,3"),
    opset: int = typer.Option(DEFAULTS.opset, help="ONNX opset; the export fails if the file has another"),
    checkpoint: Optional[Path] = typer.Option(None, help=f"weights (default: the shipped artifacts/{SHIPPED_CHECKPOINT.name})"),
    height: int = typer.Option(DEFAULTS.height, min=16),
    width: int = typer.Option(DEFAULTS.width, min=16),
    dynamic: bool = typer.Option(False, "--dynamic", help="symbolic H and W instead of a static size"),
    out: Path = typer.Option(DEFAULTS.out, help="bundle directory (replaced only by a complete, validated bundle)"),
    providers: Optional[str] = typer.Option(None, help="comma-separated providers to validate and profile besides the CPU provider (default: every usable one)"),
    precision: str = typer.Option(",".join(DEFAULTS.precisions), help="precision variants to build, validate, gate and time on every provider that offers them: fp32, bf16 (OpenVINO), int8 (QDQ graphs), fp16 (graphs for GPUs); one that fails is left out of the bundle with its figures"),
    gate_frames: int = typer.Option(DEFAULTS.gate_frames, min=2, help="frames per synthetic clip of the accuracy gate (the Aloe clip has its protocol's 30)"),
    aloe: Optional[Path] = typer.Option(None, help="folder with aloeL.jpg, aloeR.jpg, aloeGT.png for the accuracy gate (default: OpenCV's sample data where installed)"),
    frames: int = typer.Option(DEFAULTS.frames, min=1, help="closed-loop validation length"),
    atol: float = typer.Option(DEFAULTS.atol, help="px: max |onnx - torch| open loop; closed loop the p99 (p99.9 within 10x, every pixel within 40x)"),
    no_simplify: bool = typer.Option(False, "--no-simplify", help="skip onnxsim"),
    no_cpu_layout: bool = typer.Option(False, "--no-cpu-layout", help="skip the exact rewrites for ONNX Runtime's blocked CPU layout"),
    skip_profile: bool = typer.Option(False, "--skip-profile"),
    random_init: bool = typer.Option(False, "--random-init", help="untrained weights of --preset (profiling only)"),
    preset: str = typer.Option(DEFAULTS.preset, help="preset for --random-init"),
    profile_runs: int = typer.Option(DEFAULTS.profile_runs, min=1, help="timed runs per graph and provider"),
    threads: int = typer.Option(DEFAULTS.threads, min=0, help="intra-op threads for ONNX Runtime and torch (0: their defaults)"),
) -> None:
    options = ExportOptions(
        k=parse_k(k), opset=opset, checkpoint=checkpoint, height=height, width=width, dynamic=dynamic, out=out,
        providers=comma_list(providers) or None, frames=frames, atol=atol,
        precisions=comma_list(precision), gate_frames=gate_frames, aloe=aloe,
        simplify=not no_simplify, cpu_layout=not no_cpu_layout, profile=not skip_profile, random_init=random_init, preset=preset,
        profile_runs=profile_runs, threads=threads,
    )
    if random_init and checkpoint:
        raise typer.BadParameter("--random-init and --checkpoint exclude each other")
    if not atol > 0:  # bad values are usage errors (exit 2), as the ranges of the options above
        raise typer.BadParameter(f"must be > 0 px, got {atol}", param_hint="--atol")
    if not MIN_OPSET <= opset <= MAX_OPSET:
        raise typer.BadParameter(f"the exporter writes opsets {MIN_OPSET}..{MAX_OPSET}, got {opset}", param_hint="--opset")
    if preset not in RecSMConfig.preset_names():
        raise typer.BadParameter(f"unknown preset {preset!r}; choose one of {', '.join(RecSMConfig.preset_names())}", param_hint="--preset")
    if not options.precisions:
        raise typer.BadParameter("name at least one precision variant, e.g. fp32", param_hint="--precision")
    for name in options.precisions:
        try:
            precision_spec(name)
        except ValueError as error:
            raise typer.BadParameter(str(error), param_hint="--precision") from error
    try:
        report = export_bundle(options, log=lambda m: console.print(f"[dim]{escape(m)}[/dim]"))
    except (ExportError, OSError) as error:  # OSError: a full or read-only disk too
        console.print(f"[red]error:[/red] {escape(str(error))}")
        raise typer.Exit(1)
    for table in summary_tables(report):
        console.print(table)
    if not report.manifest.model["trained"]:
        console.print("[bold yellow]WARNING: this bundle holds UNTRAINED random weights (--random-init); its disparities are meaningless.[/bold yellow]")
    console.print(f"bundle written to {report.bundle}")


def main() -> None:
    app()
