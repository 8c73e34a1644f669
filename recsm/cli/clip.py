"""recsm-clip: write a generated stereo clip (side-by-side video + KITTI-like folders)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..data.clip_writer import write_clip_folders, write_side_by_side_video
from ..data.synthetic import SAMPLE_SEED, generate_clip

app = typer.Typer(add_completion=False, help=__doc__)


@app.command()
def run(
    out: Path = typer.Argument(..., help="folder to write: stereo.mkv (side-by-side, lossless), disp/ (KITTI PNGs)"),
    images: bool = typer.Option(False, "--images", help="also left/ and right/ PNG folders"),
    seed: int = typer.Option(SAMPLE_SEED, help="scene seed (default: the shipped sample's)"),
    frames: int = typer.Option(30),
    height: int = typer.Option(256),
    width: int = typer.Option(512),
) -> None:
    clip = generate_clip(seed, height, width, frames)
    write_clip_folders(clip, out, images=images)
    write_side_by_side_video(clip, out / "stereo.mkv")
    typer.echo(f"wrote {frames} frames of seed {seed} at {height}x{width} to {out}")


def main() -> None:
    app()
