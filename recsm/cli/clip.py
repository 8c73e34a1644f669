"""recsm-clip: write a generated stereo clip (side-by-side video + KITTI-like folders)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from recsm.data.clip_writer import write_clip_folders, write_side_by_side_video
from recsm.data.synthetic import SAMPLE_SEED, generate_clip

app = typer.Typer(add_completion=False, help=__doc__)


@app.command()
def run(
    out: Path = typer.Argument(..., help="folder to write: stereo.mkv (side-by-side, lossless), disp/ (KITTI PNGs)"),
    images: bool = typer.Option(False, "--images", help="also left/ and right/ PNG folders"),
    seed: int = typer.Option(SAMPLE_SEED, help="scene seed (default: the shipped sample's)"),
    frames: int = typer.Option(30),
    height: int = typer.Option(256),
    width: int = typer.Option(512),
    generator: str = typer.Option("flying", help="'flying' (objects textured with real photographs) or 'road' (procedural road scenes)"),
    texture_bank: Optional[Path] = typer.Option(None, help="texture bank folder for --generator flying; built there if missing"),
    camera_effects: bool = typer.Option(True, help="per-view camera realism (exposure, colour, blur, vignetting, noise, JPEG); geometry untouched"),
) -> None:
    if generator == "road":
        clip = generate_clip(seed, height, width, frames)
    elif generator == "flying":
        from recsm.data.flying import generate_flying_clip
        from recsm.data.texture_bank import TextureBank, ensure_texture_bank

        try:
            bank = TextureBank.load(ensure_texture_bank(texture_bank, log=typer.echo))
        except (ValueError, FileNotFoundError, FileExistsError) as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(1)
        clip = generate_flying_clip(seed, height, width, frames, bank)
    else:
        raise typer.BadParameter(f"unknown generator {generator!r}; use 'flying' or 'road'")
    if camera_effects:
        from recsm.data.sensor_effects import seen_by_rig

        clip = seen_by_rig(clip)
    write_clip_folders(clip, out, images=images)
    write_side_by_side_video(clip, out / "stereo.mkv")
    typer.echo(f"wrote {frames} frames of {generator} seed {seed} at {height}x{width} to {out}")


def main() -> None:
    app()
