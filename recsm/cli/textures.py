"""recsm-textures: build a texture bank (the photographs the flying-objects generator paints on its surfaces)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(add_completion=False, help=__doc__)


@app.command()
def run(
    out: Path = typer.Argument(..., help="bank folder to write (PNGs + bank.json); an existing bank there is replaced once the new one is whole"),
    source: Optional[list[Path]] = typer.Option(None, "--source", help="file or folder of photographs, repeatable (default: the installed packages' photographs)"),
    exclude_bank: Optional[list[Path]] = typer.Option(None, "--exclude-bank", help="leave out every photograph of this bank, repeatable: a bank disjoint from training's, for dev clips"),
    max_side: int = typer.Option(1280, min=96, help="longer side of each stored photograph, pixels"),
) -> None:
    from recsm.data.texture_bank import build_texture_bank

    try:
        report = build_texture_bank(out, source or None, max_side=max_side, exclude_banks=exclude_bank or [])
    except (ValueError, FileNotFoundError, FileExistsError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1)
    kinds = Counter(_kind(why) for _, why in report.refused)
    typer.echo(f"texture bank: {len(report.entries)} photographs in {out}; {len(report.refused)} files refused"
               + (": " + ", ".join(f"{count} {kind}" for kind, count in kinds.most_common()) if kinds else "")
               + f" ({out / 'bank.json'} says which and why)")


def _kind(why: str) -> str:
    """A refusal's reason without the file it names or its figures: what to count it as."""
    if "evaluation view" in why:
        return "evaluation views"
    return why.split(" (")[0]


def main() -> None:
    app()
