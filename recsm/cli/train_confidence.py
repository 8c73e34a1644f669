"""recsm-train-confidence: train the confidence head on the frozen network (recsm/training/confidence.py)."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.markup import escape

from recsm.model.checkpoint import CheckpointError
from recsm.training.confidence import ConfidenceTrainConfig, train_confidence

from recsm_export.cli.config_options import config_command

app = typer.Typer(add_completion=False, help=__doc__)
console = Console(stderr=True, soft_wrap=True)


def run(cfg: ConfidenceTrainConfig) -> None:
    try:
        report = train_confidence(cfg, log=lambda m: console.print(escape(m)))
    except (ValueError, FileNotFoundError, CheckpointError) as error:
        console.print(f"[red]error:[/red] {escape(str(error))}")
        raise typer.Exit(1)
    held = report["held_out"]
    console.print(f"done: held-out ECE {held['ece']:.4f}, AUSE {held['ause']:.4f}, D1 at 85 % {100 * held['d1_at_85']:.2f} %; "
                  f"weights at {report['checkpoint']}")


config_command(app, ConfidenceTrainConfig, run)


def main() -> None:
    app()
