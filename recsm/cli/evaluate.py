"""recsm-eval: closed-loop evaluation of a checkpoint on held-out generated clips, beside
StereoSGBM and copy-previous."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from ..checkpoint import CheckpointError, load_checkpoint
from ..data.synthetic import EVAL_SEEDS, generate_clip
from ..evaluation import evaluate_clips

app = typer.Typer(add_completion=False, help=__doc__)
console = Console()


def _parse_ints(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated integers, got {text!r}")


def render_table(report: dict) -> Table:
    table = Table(title="closed-loop evaluation (means over frames 1..N-1)")
    for column in ("method", "EPE", "D1 %", "bad-3 %", "TEPE", "density %", "drift (D1 last10/first10, worst clip)"):
        table.add_column(column, justify="right")
    for name, row in report["summary"].items():
        table.add_row(name, f"{row['epe']:.3f}", f"{100 * row['d1']:.2f}", f"{100 * row['bad3']:.2f}", f"{row['tepe']:.3f}",
                      f"{100 * row['density']:.1f}", f"{row['drift_d1_last10_over_first10_max']:.2f}")
    return table


@app.command()
def run(
    checkpoint: Path = typer.Option(Path("artifacts/recsm-lite.safetensors"), help="weights to evaluate"),
    seeds: str = typer.Option(",".join(map(str, EVAL_SEEDS[:4])), help="clip seeds (default: the reserved evaluation seeds)"),
    frames: int = typer.Option(30),
    height: int = typer.Option(256),
    width: int = typer.Option(512),
    k: Optional[str] = typer.Option(None, help="comma-separated K values (default 1..num_scs)"),
    out: Optional[Path] = typer.Option(None, help="write the JSON report here"),
    threads: int = typer.Option(0, help="torch threads (0: default)"),
) -> None:
    import torch

    if threads:
        torch.set_num_threads(threads)
    try:
        model = load_checkpoint(checkpoint)
    except CheckpointError as error:
        console.print(f"[red]error:[/red] {error}")
        raise typer.Exit(2)
    ks = _parse_ints(k) if k else list(range(1, model.cfg.num_scs + 1))
    bad = [v for v in ks if not 1 <= v <= model.cfg.num_scs]
    if bad:
        raise typer.BadParameter(f"K {bad[0]} is outside 1..{model.cfg.num_scs} for this checkpoint")
    clips = [generate_clip(s, height, width, frames) for s in _parse_ints(seeds)]
    report = evaluate_clips(model, clips, ks)
    report["checkpoint"] = str(checkpoint)
    console.print(render_table(report))
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=1))
        console.print(f"report written to {out}")


def main() -> None:
    app()
