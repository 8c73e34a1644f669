"""recsm-train: train RecSM on generated clips (or KITTI) with the paper's loss and LR shape."""

from __future__ import annotations

import time

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from recsm.model.checkpoint import CheckpointError
from recsm.model.config import RecSMConfig
from recsm.training.trainer import TrainConfig, train

from recsm_export.cli.config_options import config_command

app = typer.Typer(add_completion=False, help=__doc__)
console = Console(stderr=True, soft_wrap=True)  # an error stays on one line, whatever the terminal width


def run(cfg: TrainConfig) -> None:
    if cfg.preset not in RecSMConfig.preset_names():  # a bad value of an option: typer's usage error (exit 2)
        raise typer.BadParameter(f"unknown preset {cfg.preset!r}; choose one of {', '.join(RecSMConfig.preset_names())}")
    columns = (TextColumn("training"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.3f}"),
               TextColumn("{task.fields[speed]:.2f} steps/s"), TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task("train", total=cfg.steps, loss=float("nan"), speed=0.0)
        started, first_step = time.time(), None

        def on_step(step: int, total: int, loss: float) -> None:
            nonlocal first_step
            first_step = step - 1 if first_step is None else first_step
            bar.update(task, completed=step, loss=loss, speed=(step - first_step) / max(time.time() - started, 1e-6))

        try:
            result = train(cfg, progress=on_step, log=lambda m: bar.console.print(m))
        except (ValueError, FileNotFoundError, CheckpointError) as error:
            console.print(f"[red]error:[/red] {escape(str(error))}")
            raise typer.Exit(1)
    console.print(f"done: {result.steps_done} steps in {result.seconds:.0f} s, final loss {result.final_loss:.3f}; weights at {result.checkpoint}")


config_command(app, TrainConfig, run)


def main() -> None:
    app()
