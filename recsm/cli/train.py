"""recsm-train: train RecSM on generated clips (or KITTI) with the paper's loss and LR shape."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ..checkpoint import CheckpointError
from ..config import RecSMConfig
from ..training.trainer import TrainConfig, train

app = typer.Typer(add_completion=False, help=__doc__)
console = Console(stderr=True, soft_wrap=True)  # an error stays on one line, whatever the terminal width


@app.command()
def run(
    preset: str = typer.Option("lite", help=f"model preset: {', '.join(RecSMConfig.preset_names())}"),
    upsample_guidance: Optional[float] = typer.Option(None, help="weight of the convex upsampler's fixed joint-bilateral term (0: off); default: the preset's"),
    upsample_photometric: Optional[float] = typer.Option(None, help="weight of the photometric term in the output's convex upsampling (0: off); default: the preset's"),
    keyframe_steps: Optional[int] = typer.Option(None, help="passes of the step the keyframe path adds at inference (the validation's keyframes); default: the preset's"),
    k: int = typer.Option(3, help="number of stacked SCS blocks to train"),
    data: str = typer.Option("synthetic", help="'synthetic' (generated clips) or 'kitti'"),
    data_root: Optional[Path] = typer.Option(None, help="KITTI training folder (with --data kitti)"),
    steps: int = typer.Option(20_000, help="optimizer steps (the LR schedule spans them)"),
    batch_size: int = typer.Option(4),
    crop: tuple[int, int] = typer.Option((192, 384), help="training crop H W"),
    out: Path = typer.Option(Path("runs/lite"), help="folder for checkpoints and logs"),
    resume: bool = typer.Option(False, help="continue from OUT/train_state.safetensors"),
    init_from: Optional[Path] = typer.Option(None, help="start from these weights (fine-tune) with a fresh schedule"),
    reinitialise: Optional[list[str]] = typer.Option(None, metavar="MODULE", help="module (e.g. mrems.1) that starts fresh instead of from --init-from; repeatable"),
    train_only: Optional[list[str]] = typer.Option(None, metavar="MODULE", help="module to optimise, the rest frozen as --init-from left it; repeatable"),
    seed: int = typer.Option(0),
    sequence_length: int = typer.Option(3, help="frames unrolled per sample (keyframe + steps)"),
    pool_clips: int = typer.Option(160, help="generated training clips kept in the pool"),
    clip_size: tuple[int, int] = typer.Option((256, 512), help="H W of the generated clips (the pool and the validation clips); --crop is cut from them"),
    eval_every: int = typer.Option(500),
    checkpoint_every: int = typer.Option(250),
    threads: int = typer.Option(0, help="torch threads (0: default)"),
    flying_fraction: float = typer.Option(0.0, help="share of the clip pool from the flying-objects generator (real photographs as textures)"),
    texture_bank: Optional[Path] = typer.Option(None, help="texture bank folder; built there from the installed packages' photographs if missing"),
    camera_effects: bool = typer.Option(False, help="per-view camera realism: exposure, colour, blur, vignetting, noise, JPEG"),
    static_probability: float = typer.Option(0.0, help="share of sequences that repeat one frame (a still scene)"),
    road_photo_fraction: float = typer.Option(0.0, help="share of the road clips with photographs on half their surfaces (needs --texture-bank)"),
    settle_weight: float = typer.Option(0.0, help="weight of |step(c) - c| on still sequences, c the model's own output"),
    consistency_weight: float = typer.Option(0.0, help="weight of the contraction term |step(c + noise) - step(c)|"),
    consistency_noise: float = typer.Option(0.5, help="amplitude (px) of the noise added to the context for that term"),
    context_iterations: int = typer.Option(0, help="the second frame's own-output context first runs 0..N more steps on the first frame (no gradient): states a long stream reaches"),
    occluded_weight: float = typer.Option(0.0, help="weight of occluded pixels (left view only, the left border's band included) relative to valid ones; 0 leaves them unsupervised"),
    peak_lr: float = typer.Option(4e-4, help="the learning rate's plateau (the paper's 4e-4); lower for a gentle fine-tune"),
    average_from: Optional[int] = typer.Option(None, help="from this step on, keep a running mean of the weights (OUT/model_average.safetensors)"),
    average_every: int = typer.Option(25, help="steps between the weights that enter the mean (with --average-from)"),
) -> None:
    if preset not in RecSMConfig.preset_names():
        raise typer.BadParameter(f"unknown preset {preset!r}; choose one of {', '.join(RecSMConfig.preset_names())}")
    cfg = TrainConfig(
        preset=preset, upsample_guidance=upsample_guidance, upsample_photometric=upsample_photometric, keyframe_steps=keyframe_steps, k=k, data=data, data_root=str(data_root) if data_root else None, steps=steps,
        batch_size=batch_size, crop=tuple(crop), out=str(out), resume=resume, seed=seed,
        init_from=str(init_from) if init_from else None,
        reinitialise=tuple(reinitialise or ()), train_only=tuple(train_only or ()),
        sequence_length=sequence_length, pool_clips=pool_clips, clip_size=tuple(clip_size), eval_every=eval_every,
        checkpoint_every=checkpoint_every, threads=threads, flying_fraction=flying_fraction,
        texture_bank=str(texture_bank) if texture_bank else None, camera_effects=camera_effects,
        static_probability=static_probability, road_photo_fraction=road_photo_fraction, settle_weight=settle_weight,
        consistency_weight=consistency_weight, consistency_noise=consistency_noise, peak_lr=peak_lr,
        occluded_weight=occluded_weight, context_iterations=context_iterations,
        average_from=average_from, average_every=average_every,
    )
    columns = (TextColumn("training"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.3f}"),
               TextColumn("{task.fields[speed]:.2f} steps/s"), TimeElapsedColumn(), TimeRemainingColumn())
    import time

    with Progress(*columns, console=console) as bar:
        task = bar.add_task("train", total=steps, loss=float("nan"), speed=0.0)
        started = [time.time(), None]

        def on_step(step: int, total: int, loss: float) -> None:
            if started[1] is None:
                started[1] = step - 1
            rate = (step - started[1]) / max(time.time() - started[0], 1e-6)
            bar.update(task, completed=step, loss=loss, speed=rate)

        try:
            result = train(cfg, progress=on_step, log=lambda m: bar.console.print(m))
        except (ValueError, FileNotFoundError, CheckpointError) as error:
            console.print(f"[red]error:[/red] {error}")
            raise typer.Exit(1)
    console.print(f"done: {result.steps_done} steps in {result.seconds:.0f} s, final loss {result.final_loss:.3f}; weights at {result.checkpoint}")
    if result.average_checkpoint is not None:
        console.print(f"weight average at {result.average_checkpoint}")


def main() -> None:
    app()
