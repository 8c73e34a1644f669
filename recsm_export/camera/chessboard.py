"""A stereo rig's calibration found from chessboard pairs (`calibrate_folder`): pairs -> corners
(cv2.findChessboardCorners + cornerSubPix) -> each camera (cv2.calibrateCamera) -> the pair (cv2.stereoCalibrate,
intrinsics fixed) -> rectification (cv2.stereoRectify).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .rig import CalibrationError, StereoCalibration

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm"}
MIN_PAIRS = 5  # fewer views than this leave the focal length and distortion poorly determined


@dataclass
class CalibrationRun:
    calibration: StereoCalibration
    used: list[str]  # pair names whose board was found in both views
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (pair name, why)
    left_rms: float = 0.0
    right_rms: float = 0.0


# --- finding the pairs and the corners ------------------------------------------------------------


def find_pairs(folder: str | os.PathLike) -> list[tuple[str, Path, Path]]:
    """(name, left, right) for every stereo pair in `folder`: `left/` and `right/` subfolders with the
    same file names, or files named left<ID>.<ext> and right<ID>.<ext> side by side."""
    root = Path(folder)
    if not root.is_dir():
        raise CalibrationError(f"{root}: not a folder")
    images = lambda d: {p.name: p for p in sorted(d.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
    if (root / "left").is_dir() and (root / "right").is_dir():
        lefts, rights = images(root / "left"), images(root / "right")
        return [(name, lefts[name], rights[name]) for name in sorted(lefts) if name in rights]
    files = images(root)
    pairs = []
    for name, path in files.items():
        match = re.fullmatch(r"(?i)left(.*)", path.stem)
        if not match:
            continue
        partner = next((p for n, p in files.items() if Path(n).stem.lower() == f"right{match.group(1)}".lower()), None)
        if partner is not None:
            pairs.append((path.stem[4:] or path.stem, path, partner))
    return pairs


def board_points(board: tuple[int, int], square: float) -> np.ndarray:
    """The inner corners of a cols x rows board in its own plane (metres), in OpenCV's corner order."""
    cols, rows = board
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return grid


def find_corners(image_bgr: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY) if image_bgr.ndim == 3 else image_bgr
    found, corners = cv2.findChessboardCorners(grey, board, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    return cv2.cornerSubPix(grey, corners, (11, 11), (-1, -1), criteria)


def calibrate_folder(folder: str | os.PathLike, board: tuple[int, int] = (9, 6), square: float = 0.025,
                     min_pairs: int = MIN_PAIRS) -> CalibrationRun:
    """Calibrate the rig from the chessboard pairs in `folder` (board: inner corners, cols x rows;
    square: side in metres). Raises CalibrationError when too few pairs show the board."""
    pairs = find_pairs(folder)
    if not pairs:
        raise CalibrationError(f"{folder}: no stereo pairs (expected left/ and right/ folders, or leftNN/rightNN images)")
    object_points, left_points, right_points, used, skipped = [], [], [], [], []
    size = None
    for name, left_path, right_path in pairs:
        left, right = cv2.imread(str(left_path)), cv2.imread(str(right_path))
        if left is None or right is None:
            skipped.append((name, "unreadable image"))
            continue
        if left.shape != right.shape:
            skipped.append((name, f"left {left.shape[1]}x{left.shape[0]} and right {right.shape[1]}x{right.shape[0]} differ"))
            continue
        this_size = (left.shape[1], left.shape[0])
        if size is not None and this_size != size:
            skipped.append((name, f"{this_size[0]}x{this_size[1]}, the other pairs are {size[0]}x{size[1]}"))
            continue
        corners_left, corners_right = find_corners(left, board), find_corners(right, board)
        if corners_left is None or corners_right is None:
            where = "either view" if corners_left is None and corners_right is None else ("the left view" if corners_left is None else "the right view")
            skipped.append((name, f"no {board[0]}x{board[1]} chessboard found in {where}"))
            continue
        size = this_size
        object_points.append(board_points(board, square))
        left_points.append(corners_left)
        right_points.append(corners_right)
        used.append(name)
    if len(used) < min_pairs:
        reasons = "; ".join(f"{n}: {why}" for n, why in skipped[:5])
        raise CalibrationError(f"{folder}: the board was found in {len(used)} of {len(pairs)} pairs, at least {min_pairs} are needed"
                               + (f" ({reasons})" if reasons else ""))
    left_rms, k1, d1, _, _ = cv2.calibrateCamera(object_points, left_points, size, None, None)
    right_rms, k2, d2, _, _ = cv2.calibrateCamera(object_points, right_points, size, None, None)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
    rms, k1, d1, k2, d2, r, t, _, _ = cv2.stereoCalibrate(object_points, left_points, right_points, k1, d1, k2, d2, size,
                                                         flags=cv2.CALIB_FIX_INTRINSIC, criteria=criteria)
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(k1, d1, k2, d2, size, r, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    calibration = StereoCalibration(size, k1, d1, k2, d2, r, t, r1, r2, p1, p2, q, float(rms), source=str(folder))
    return CalibrationRun(calibration, used, skipped, float(left_rms), float(right_rms))
