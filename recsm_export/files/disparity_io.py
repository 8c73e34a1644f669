"""Disparity files: KITTI 16-bit PNG (disparity * 256, 0 = invalid). numpy + OpenCV only."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from recsm_export.files.staging import write_file_atomically

KITTI_SCALE = 256.0


def write_kitti_png(path: str | os.PathLike, disparity: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write HxW disparity (px) as KITTI uint16 PNG; invalid, non-finite or <= 0 pixels become 0."""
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
    write_png(path, np.where(ok, scaled, 0).astype(np.uint16))


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """A PNG written whole (encoded in memory, then staging.write_file_atomically): cv2.imwrite
    reports success on a full disk and leaves a truncated file."""
    ok, data = cv2.imencode(".png", image)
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
