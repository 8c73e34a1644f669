"""Disparity files: KITTI 16-bit PNG (disparity * 256, 0 = invalid). numpy + OpenCV only."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from recsm_export.files.staging import write_file_atomically

KITTI_SCALE = 256.0


def png_parameters(level: int | None) -> list[int]:
    """cv2.imencode's parameters for a zlib level 0..9; None: OpenCV's defaults. Level 0 stores the rows
    unfiltered too (a filter is worth its time only when zlib compresses after it)."""
    if level is None:
        return []
    if isinstance(level, bool) or not (isinstance(level, int) and 0 <= level <= 9):
        raise ValueError(f"PNG compression must be a zlib level 0..9, got {level!r}")
    unfiltered = getattr(cv2, "IMWRITE_PNG_FILTER", None)  # OpenCV 4.12 and later choose the filter
    if level == 0 and unfiltered is not None:
        return [cv2.IMWRITE_PNG_COMPRESSION, 0, unfiltered, cv2.IMWRITE_PNG_FILTER_NONE]
    return [cv2.IMWRITE_PNG_COMPRESSION, level]


def write_kitti_png(path: str | os.PathLike, disparity: np.ndarray, valid: np.ndarray | None = None,
                    compression: int | None = None) -> None:
    """Write HxW disparity (px) as KITTI uint16 PNG; invalid, non-finite or <= 0 pixels become 0.
    compression: a zlib level (png_parameters)."""
    disparity = np.asarray(disparity)
    if disparity.ndim != 2:
        raise ValueError(f"disparity must be HxW, got shape {disparity.shape}")
    # float32 stays float32 (x 256 is exact there): recsm-run's writer encodes every frame.
    if disparity.dtype != np.float32:
        disparity = disparity.astype(np.float64)
    ok = np.isfinite(disparity) & (disparity > 0)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    with np.errstate(invalid="ignore"):  # non-finite pixels are zeroed below
        scaled = np.clip(np.rint(disparity * KITTI_SCALE), 1, 65535)
    write_png(path, np.where(ok, scaled, 0).astype(np.uint16), compression)


def write_png(path: str | os.PathLike, image: np.ndarray, compression: int | None = None) -> None:
    """A PNG written whole (encoded in memory, then staging.write_file_atomically): cv2.imwrite
    reports success on a full disk and leaves a truncated file. compression: a zlib level (png_parameters)."""
    ok, data = cv2.imencode(".png", image, png_parameters(compression))
    if not ok:
        raise OSError(f"{path}: could not encode the PNG")
    write_file_atomically(path, data.tobytes())


def read_kitti_png(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """-> (disparity float32 px, valid bool). Raises ValueError if the file is not a 16-bit PNG."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such disparity file")
    encoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if encoded is None:
        raise ValueError(f"{path}: not a readable image")
    if encoded.dtype != np.uint16 or encoded.ndim != 2:
        raise ValueError(f"{path}: KITTI disparity must be a single-channel 16-bit PNG, got {encoded.dtype} with shape {encoded.shape}")
    valid = encoded > 0
    return encoded.astype(np.float32) / KITTI_SCALE, valid
