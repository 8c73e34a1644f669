"""recsm-compare: checkpoints side by side on the held-out generated dev clips, each against the
first clip by clip (paired differences with their standard error), with still-frame and
seed-perturbation figures: what a training run is judged by before it ships."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from ..checkpoint import CheckpointError, load_checkpoint
from ..dev_set import Comparison, DevSetConfig, PairedDifference, build_dev_clips, compare, score_checkpoint

app = typer.Typer(add_completion=False, help=__doc__)
console = Console()


def _difference(value: PairedDifference | None, first: bool) -> str:
    if value is None:
        return "-"
    if first:
        return "reference"
    return f"{value.mean:+.2f} ± {value.standard_error:.2f} ({value.worse_clips}/{value.better_clips})"


def _spread(values) -> str:
    import numpy as np

    return "-" if len(values) == 0 else f"{np.median(values):.3f}/{np.max(values):.3f}"


def render_table(comparison: Comparison) -> Table:
    cfg = comparison.cfg
    table = Table(title=f"dev clips ({cfg.flying_clips} flying, {cfg.road_clips} road, {cfg.frames} frames of "
                        f"{cfg.height}x{cfg.width}), D1 % of frames 1..N-1, closed loop",
                  caption="vs first: points ± standard error (clips worse/better); still: p99 |d10-d9| px of a frame "
                          "given 10 times; seed: p99 gap after a ±0.01 px seed change; median/max over the clips")
    for column in ("checkpoint", "flying D1 %", "vs first", "road D1 %", "vs first", "still p99", "seed p99"):
        table.add_column(column, justify="right")
    for index, score in enumerate(comparison.scores):
        flying = f"{100 * score.flying_d1.mean():.2f}" if len(score.flying_d1) else "-"
        road = f"{100 * score.road_d1.mean():.2f}" if len(score.road_d1) else "-"
        table.add_row(score.name, flying, _difference(comparison.flying[index], index == 0), road,
                      _difference(comparison.road[index], index == 0), _spread(score.still_p99), _spread(score.seed_p99))
    return table


def comparison_json(comparison: Comparison) -> dict:
    from dataclasses import asdict

    return {"dev_set": asdict(comparison.cfg),
            "checkpoints": [{**score.to_json(),
                             "flying_vs_first": asdict(f) if f else None, "road_vs_first": asdict(r) if r else None}
                            for score, f, r in zip(comparison.scores, comparison.flying, comparison.road)]}


@app.command()
def run(
    checkpoints: List[Path] = typer.Argument(..., help="weights to compare; the first is the reference"),
    texture_bank: Optional[Path] = typer.Option(None, help="the bank training used (built there if missing); needed for flying clips"),
    flying_clips: int = typer.Option(DevSetConfig.flying_clips),
    road_clips: int = typer.Option(DevSetConfig.road_clips),
    frames: int = typer.Option(DevSetConfig.frames),
    height: int = typer.Option(DevSetConfig.height),
    width: int = typer.Option(DevSetConfig.width),
    stability_clips: int = typer.Option(DevSetConfig.stability_clips, help="flying clips also measured for stability"),
    camera_effects: bool = typer.Option(DevSetConfig.camera_effects, help="record each flying clip through a drawn camera rig"),
    threads: int = typer.Option(0, help="torch threads (0: default)"),
    out: Optional[Path] = typer.Option(None, help="write the per-clip figures and the differences here (JSON)"),
) -> None:
    import torch

    from ..data.texture_bank import TextureBank, ensure_texture_bank

    if threads:
        torch.set_num_threads(threads)
    try:
        cfg = DevSetConfig(flying_clips, road_clips, frames, height, width, stability_clips, camera_effects)
    except ValueError as error:
        raise typer.BadParameter(str(error))
    models = {}
    for path in checkpoints:  # all of them load before the long part starts
        try:
            models[str(path)] = load_checkpoint(path)
        except CheckpointError as error:
            console.print(f"[red]error:[/red] {error}")
            raise typer.Exit(1)
    if len(models) < len(checkpoints):
        console.print("[red]error:[/red] a checkpoint is named twice")
        raise typer.Exit(1)
    bank = None
    if cfg.flying_clips:
        if texture_bank is None:
            console.print("[red]error:[/red] flying dev clips need the texture bank training used: pass --texture-bank DIR "
                          "(or --flying-clips 0)")
            raise typer.Exit(1)
        bank = TextureBank.load(ensure_texture_bank(texture_bank, log=console.print))
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("generating dev clips", total=None)
        clips = build_dev_clips(cfg, bank)
        per_model = cfg.flying_clips + cfg.road_clips + cfg.stability_clips
        progress.update(task, description="scoring", total=per_model * len(models), completed=0)
        scores = [score_checkpoint(name, model, clips, cfg, progress=lambda: progress.advance(task))
                  for name, model in models.items()]
    comparison = compare(scores, cfg)
    console.print(render_table(comparison))
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(json.dumps(comparison_json(comparison), indent=1))
        tmp.replace(out)
        console.print(f"report written to {out}")


def main() -> None:
    app()
