"""recsm-export: RecSM -> per-K ONNX step graphs + keyframe graph, simplified, validated against
torch (open and closed loop), profiled, and written as a self-contained bundle."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from recsm_export.errors import ExportError
from recsm_export.cli.config_options import config_command
from recsm_export.export.pipeline import ExportOptions, ExportReport, export_bundle
from recsm_export.runtime.providers import short_name

app = typer.Typer(add_completion=False, help=__doc__)
console = Console(stderr=True, soft_wrap=True)  # an error stays on one line, whatever the terminal width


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


def run(options: ExportOptions) -> None:
    """The options as ExportOptions (generated from its fields, a bad value its field's usage error, exit 2)."""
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


config_command(app, ExportOptions, run)


def main() -> None:
    app()
