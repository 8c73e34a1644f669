"""recsm-calibrate: calibrate a stereo rig from chessboard pairs and write one OpenCV YAML file.

Exit codes: 0 written; 1 bad input (nothing written).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
import typer
from rich.console import Console
from rich.markup import escape

from recsm_export.camera.calibration import CalibrationError, calibrate_folder, find_pairs, save_calibration
from recsm_export.camera.rectify import Rectifier

app = typer.Typer(add_completion=False, help=__doc__)
console = Console(stderr=True, soft_wrap=True)  # an error stays on one line, whatever the terminal width


def parse_board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r}: give the inner corners as COLSxROWS, e.g. 9x6") from None
    if cols < 2 or rows < 2:
        raise typer.BadParameter(f"{text!r}: a board needs at least 2x2 inner corners")
    return cols, rows


def rectified_preview(left: np.ndarray, right: np.ndarray, rectifier: Rectifier, spacing: int = 32) -> np.ndarray:
    """Both rectified views side by side with horizontal lines: a point must sit on the same line in both."""
    left_r, right_r = rectifier(left, right)
    picture = np.concatenate([left_r, right_r], axis=1)
    for y in range(spacing // 2, picture.shape[0], spacing):
        cv2.line(picture, (0, y), (picture.shape[1] - 1, y), (0, 255, 0), 1)
    return picture


def write_image(path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(path.suffix or ".png", image)
    if not ok:
        raise OSError(f"{path}: cannot encode the preview")
    temporary = path.with_name(f".{path.name}.partial")
    temporary.write_bytes(data.tobytes())
    os.replace(temporary, path)


@app.command()
def calibrate(
    folder: Path = typer.Argument(..., help="chessboard pairs: left/ and right/ folders, or leftNN/rightNN images"),
    board: str = typer.Option("9x6", help="inner corners of the chessboard, COLSxROWS"),
    square: float = typer.Option(0.025, help="side of one square, metres"),
    out: Path = typer.Option(Path("calibration.yaml"), help="calibration file (OpenCV FileStorage .yaml/.yml/.xml)"),
    preview: Optional[Path] = typer.Option(None, help="rectified preview picture (default: next to --out, <name>_preview.png)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing calibration file"),
) -> None:
    corners = parse_board(board)
    if square <= 0:
        raise typer.BadParameter(f"--square must be positive (metres), got {square}")
    preview = preview or out.with_name(f"{out.stem}_preview.png")
    for path in (out, preview):
        if path.exists() and not overwrite:
            console.print(f"[red]error:[/red] {escape(str(path))} exists; pass --overwrite to replace it")
            raise typer.Exit(1)
    try:
        result = calibrate_folder(folder, corners, square)
    except CalibrationError as error:
        console.print(f"[red]error:[/red] {escape(str(error))}")
        raise typer.Exit(1)
    for name, why in result.skipped:
        console.print(f"[yellow]skipped[/yellow] {escape(name)}: {escape(why)}")
    calibration = result.calibration
    rectifier = Rectifier(calibration)
    first = next(p for p in find_pairs(folder) if p[0] == result.used[0])
    picture = rectified_preview(cv2.imread(str(first[1])), cv2.imread(str(first[2])), rectifier)
    save_calibration(out, calibration)
    write_image(preview, picture)
    fx, baseline = calibration.fx, calibration.baseline
    console.print(f"{len(result.used)} of {len(result.used) + len(result.skipped)} pairs used; RMS reprojection error "
                  f"{calibration.rms:.3f} px (left {result.left_rms:.3f}, right {result.right_rms:.3f}); "
                  f"rectified fx {fx:.1f} px, baseline {baseline:.4f} m; {calibration.image_size[0]}x{calibration.image_size[1]}")
    console.print(f"wrote {out} and {preview}")


def main() -> None:
    app()
