"""recsm-compare: checkpoints side by side on the held-out generated dev clips, each one against the
first checkpoint clip by clip (paired differences with their standard error), with still-frame and
seed-perturbation figures: what a training run is judged by before it ships."""

from __future__ import annotations

from pathlib import Path
from typing import List, NoReturn, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress
from rich.table import Table

from recsm.evaluation.dev_set import Comparison, DevSetConfig, PairedDifference, compare, score_checkpoints
from recsm.model.checkpoint import CheckpointError, load_checkpoint
from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically

app = typer.Typer(add_completion=False, help=__doc__)
console = Console()


def _difference(value: PairedDifference | None, first: bool) -> str:
    if value is None:
        return "-"
    if first:
        return "reference"
    error = "" if value.standard_error is None else f" ± {value.standard_error:.2f}"
    return f"{value.mean:+.2f}{error} ({value.worse_clips}/{value.better_clips})"


def _spread(values) -> str:
    import numpy as np

    return "-" if len(values) == 0 else f"{np.median(values):.3f}/{np.max(values):.3f}"


def render_table(comparison: Comparison) -> Table:
    cfg = comparison.cfg
    table = Table(title=f"dev clips ({cfg.flying_clips} flying, {cfg.road_clips} road, {cfg.frames} frames of "
                        f"{cfg.height}x{cfg.width}), D1 % of frames 1..N-1, closed loop",
                  caption="vs first: points ± standard error (clips worse/better); still: p99 |d10-d9| px, a frame's keyframe "
                          "output stepped 10 times on it; seed: p99 gap after a ±0.01 px seed change; median/max over the clips")
    for column in ("checkpoint", "flying D1 %", "vs first", "road D1 %", "vs first", "still p99", "seed p99"):
        table.add_column(column, justify="right")
    for index, score in enumerate(comparison.scores):
        flying = f"{100 * score.flying_d1.mean():.2f}" if len(score.flying_d1) else "-"
        road = f"{100 * score.road_d1.mean():.2f}" if len(score.road_d1) else "-"
        table.add_row(score.name, flying, _difference(comparison.flying[index], index == 0), road,
                      _difference(comparison.road[index], index == 0), _spread(score.still_p99), _spread(score.seed_p99))
    return table


def comparison_json(comparison: Comparison, inputs: dict) -> dict:
    from dataclasses import asdict

    return {"dev_set": asdict(comparison.cfg), **inputs,
            "checkpoints": [{**score.to_json(),
                             "flying_vs_first": asdict(f) if f else None, "road_vs_first": asdict(r) if r else None}
                            for score, f, r in zip(comparison.scores, comparison.flying, comparison.road)]}


def fail(message: str) -> NoReturn:
    # soft_wrap: a path in the message stays on one line to copy; escape: brackets in it are not markup.
    console.print(f"[red]error:[/red] {escape(message)}", soft_wrap=True)
    raise typer.Exit(1)


@app.command()
def run(
    checkpoints: List[Path] = typer.Argument(..., help="weights to compare; the first is the reference"),
    texture_bank: Optional[Path] = typer.Option(None, help="texture bank of the flying clips (DIR/bank.json): training's, or one built by recsm-textures --exclude-bank for unseen photographs"),
    flying_clips: int = typer.Option(DevSetConfig.flying_clips),
    road_clips: int = typer.Option(DevSetConfig.road_clips),
    frames: int = typer.Option(DevSetConfig.frames),
    height: int = typer.Option(DevSetConfig.height),
    width: int = typer.Option(DevSetConfig.width),
    stability_clips: Optional[int] = typer.Option(None, help=f"flying clips also measured for stability (default: "
                                                              f"{DevSetConfig.stability_clips}, at most --flying-clips)"),
    camera_effects: bool = typer.Option(DevSetConfig.camera_effects, help="see each flying clip through a camera rig drawn from its seed"),
    threads: int = typer.Option(0, help="torch threads (0: default)"),
    out: Optional[Path] = typer.Option(None, help="write the per-clip figures and the differences here (JSON)"),
    reuse: Optional[Path] = typer.Option(None, help="an earlier --out report: its figures of the same checkpoint files on the same dev "
                                                    "set and bank are taken once the first flying and road clip score the same again"),
) -> None:
    import time

    import torch

    from recsm.data.texture_bank import TextureBank, file_sha256

    if threads:
        torch.set_num_threads(threads)
    if stability_clips is None:
        stability_clips = min(DevSetConfig.stability_clips, max(flying_clips, 0))
    try:
        cfg = DevSetConfig(flying_clips=flying_clips, road_clips=road_clips, frames=frames, height=height, width=width,
                           stability_clips=stability_clips, camera_effects=camera_effects)
    except ValueError as error:
        raise typer.BadParameter(str(error).replace("stability clips", "--stability-clips"))
    if len({path.resolve() for path in checkpoints}) < len(checkpoints):
        fail("a checkpoint is named twice")
    models, inputs = {}, {"checkpoint_sha256": {}, "texture_bank": None}
    for path in checkpoints:  # all of them load and are checked before the long part starts
        try:
            models[str(path)] = load_checkpoint(path)
            cfg.check_model(models[str(path)], str(path))
        except (CheckpointError, ValueError) as error:
            fail(str(error))
        inputs["checkpoint_sha256"][str(path)] = file_sha256(path)
    bank = None
    if cfg.flying_clips:
        if texture_bank is None:
            fail("flying dev clips need a texture bank: pass --texture-bank DIR (training's, or one made by recsm-textures) "
                 "(or --flying-clips 0 for road clips only)")
        try:  # never built here: which photographs paint the dev clips is the user's choice, recorded by sha256
            bank = TextureBank.load(texture_bank)
        except (FileNotFoundError, ValueError) as error:
            fail(str(error))
        inputs["texture_bank"] = {"folder": str(texture_bank), "bank_json_sha256": file_sha256(texture_bank / "bank.json")}
    started = time.perf_counter()
    reused = _reused_scores(reuse, models, cfg, bank, inputs) if reuse else {}
    to_score = {name: model for name, model in models.items() if name not in reused}
    scored = {}
    if to_score:
        with Progress(console=console, transient=True) as progress:
            task = progress.add_task("dev clips", total=cfg.flying_clips + cfg.road_clips)
            scored = {s.name: s for s in score_checkpoints(to_score, cfg, bank, progress=lambda: progress.advance(task))}
    scores = [reused.get(name) or scored[name] for name in models]
    inputs["seconds"] = round(time.perf_counter() - started, 1)
    comparison = compare(scores, cfg)
    console.print(render_table(comparison))
    console.print(f"{inputs['seconds']:.0f} s for {len(models)} checkpoints"
                  + (f"; texture bank {texture_bank} (bank.json sha256 {inputs['texture_bank']['bank_json_sha256'][:12]}…)" if bank else ""))
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_file_atomically(out, json_text(comparison_json(comparison, inputs), indent=1).encode())
        console.print(f"report written to {out}")


def _reused_scores(report_path: Path, models: dict, cfg: DevSetConfig, bank, inputs: dict) -> dict:
    """The stored figures --reuse confirms, by checkpoint name; says which were taken and why the others were not."""
    from recsm.evaluation.stored_scores import StoredScoresError, confirm_stored, load_stored_report

    try:
        report = load_stored_report(report_path)
    except StoredScoresError as error:
        fail(str(error))
    bank_sha256 = inputs["texture_bank"]["bank_json_sha256"] if inputs["texture_bank"] else None
    stored = report.matching(cfg, bank_sha256, inputs["checkpoint_sha256"])
    confirmed, refused = confirm_stored(models, stored, cfg, bank)
    for name in confirmed:
        console.print(f"{name}: figures taken from {report_path} (the first flying and road clip score the same again)", soft_wrap=True)
    for name, why in refused.items():
        console.print(f"{name}: scored again, not taken from {report_path}: {why}", soft_wrap=True)
    if not stored:
        console.print(f"note: {report_path} holds none of these files on this dev set and bank; every checkpoint is scored", soft_wrap=True)
    inputs["reused_from"] = {name: str(report_path) for name in confirmed}
    return confirmed


def main() -> None:
    app()
