"""recsm-calibrate: calibrate a stereo rig from chessboard pairs and write one OpenCV YAML file.

Exit codes: 0 written; 1 bad input (nothing written).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
import typer
from rich.console import Console
from rich.markup import escape

from recsm_export.files.staging import write_file_atomically
from recsm_export.camera.calibration_files import save_calibration
from recsm_export.camera.chessboard import calibrate_folder, find_pairs
from recsm_export.camera.rig import CalibrationError
from recsm_export.camera.rectify import Rectifier

app = typer.Typer(add_completion=False, help=__doc__)
console = Console(stderr=True, soft_wrap=True)  # an error stays on one line, whatever the terminal width


def parse_board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r}: give the inner corners as COLSxROWS, e.g. 9x6") from None
    if cols < 3 or rows < 3:  # OpenCV's corner finder needs more than two corners each way
        raise typer.BadParameter(f"{text!r}: a board needs at least 3x3 inner corners")
    return cols, rows


CALIBRATION_SUFFIXES = (".yaml", ".yml", ".xml")


def check_outputs(out: Path, preview: Path, overwrite: bool) -> None:
    """CalibrationError for an output that could not be written, before anything is computed."""
    if out.suffix.lower() not in CALIBRATION_SUFFIXES:
        raise CalibrationError(f"{out}: the calibration file must end in .yaml, .yml or .xml (OpenCV FileStorage)")
    if not cv2.haveImageWriter(str(preview)):
        raise CalibrationError(f"{preview}: OpenCV has no image writer for {preview.suffix or 'a name without a suffix'} "
                               "(use .png or .jpg)")
    for path in (out, preview):
        if path.is_dir():
            raise CalibrationError(f"{path} is a folder; name a file")
        if path.exists() and not overwrite:
            raise CalibrationError(f"{path} exists; pass --overwrite to replace it")
        if not path.parent.is_dir():
            raise CalibrationError(f"{path}: its folder {path.parent} does not exist")
        if not os.access(path.parent, os.W_OK):
            raise CalibrationError(f"{path}: its folder {path.parent} is not writable")


def rectified_preview(left: np.ndarray, right: np.ndarray, rectifier: Rectifier, spacing: int = 32) -> np.ndarray:
    """Both rectified views side by side with horizontal lines: a point must sit on the same line in both."""
    left_r, right_r = rectifier(left, right)
    picture = np.concatenate([left_r, right_r], axis=1)
    for y in range(spacing // 2, picture.shape[0], spacing):
        cv2.line(picture, (0, y), (picture.shape[1] - 1, y), (0, 255, 0), 1)
    return picture


def encode_image(path: Path, image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(path.suffix, image)
    if not ok:
        raise CalibrationError(f"{path}: cannot encode the preview")
    return data.tobytes()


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
    if not (math.isfinite(square) and square > 0):
        raise typer.BadParameter(f"--square must be a positive length in metres, got {square}")
    preview = preview or out.with_name(f"{out.stem}_preview.png")
    try:
        check_outputs(out, preview, overwrite)
        result = calibrate_folder(folder, corners, square)
        for name, why in result.skipped:
            console.print(f"[yellow]skipped[/yellow] {escape(name)}: {escape(why)}")
        calibration = result.calibration
        first = next(p for p in find_pairs(folder) if p[0] == result.used[0])
        picture = encode_image(preview, rectified_preview(cv2.imread(str(first[1])), cv2.imread(str(first[2])),
                                                          Rectifier(calibration)))
        save_calibration(out, calibration)  # both outputs are ready: only a full disk can stop them now
        write_file_atomically(preview, picture)
    except (CalibrationError, OSError) as error:
        console.print(f"[red]error:[/red] {escape(str(error))}")
        raise typer.Exit(1)
    fx, baseline = calibration.fx, calibration.baseline
    console.print(f"{len(result.used)} of {len(result.used) + len(result.skipped)} pairs used; RMS reprojection error "
                  f"{calibration.rms:.3f} px (left {result.left_rms:.3f}, right {result.right_rms:.3f}); "
                  f"rectified fx {fx:.1f} px, baseline {baseline:.4f} m; {calibration.image_size[0]}x{calibration.image_size[1]}")
    console.print(f"wrote {out} and {preview}")


def main() -> None:
    app()
