"""A stereo rig's calibration stored and read back, in three formats.

- `save_calibration` writes one OpenCV FileStorage YAML with the keys OpenCV's own stereo_calib
  sample uses (M1 D1 M2 D2 R T R1 R2 P1 P2 Q) plus the image size and the RMS error.
- `load_calibration` reads that file (or stereo_calib's own intrinsics + extrinsics keys in one
  file), KITTI's `calib_cam_to_cam.txt` (cameras 02 and 03, raw or rectified), or a minimal YAML/JSON
  of an already rectified rig: fx, baseline (metres), optionally cx, cy, width, height.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cv2
import numpy as np

from recsm_export.runtime.depth import reprojection_matrix

from .rig import CalibrationError, StereoCalibration

_MATRICES = ("M1", "D1", "M2", "D2", "R", "T", "R1", "R2", "P1", "P2", "Q")
_FIELDS = ("k1", "d1", "k2", "d2", "r", "t", "r1", "r2", "p1", "p2", "q")


def save_calibration(path: str | os.PathLike, calibration: StereoCalibration) -> Path:
    """OpenCV FileStorage YAML, written whole (a temporary name, then a rename)."""
    path = Path(path)
    if path.suffix.lower() not in (".yaml", ".yml", ".xml"):
        raise CalibrationError(f"{path}: the calibration file must end in .yaml, .yml or .xml (OpenCV FileStorage)")
    temporary = path.with_name(f".{path.stem}.partial{path.suffix}")
    storage = cv2.FileStorage(str(temporary), cv2.FILE_STORAGE_WRITE)
    if not storage.isOpened():
        raise CalibrationError(f"{path}: cannot write there")
    storage.write("image_width", int(calibration.image_size[0]))
    storage.write("image_height", int(calibration.image_size[1]))
    for key, name in zip(_MATRICES, _FIELDS):
        storage.write(key, np.asarray(getattr(calibration, name), np.float64))
    storage.write("rms", float(calibration.rms if calibration.rms is not None else -1.0))
    storage.release()
    os.replace(temporary, path)
    return path


def load_calibration(path: str | os.PathLike) -> StereoCalibration:
    """Read a calibration in any of the three formats; CalibrationError names a missing key or a bad file."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such calibration file")
    try:
        calibration = _read_any(path)
    except (cv2.error, SystemError) as error:  # OpenCV's YAML parser on a damaged file
        raise CalibrationError(f"{path}: not a readable calibration file ({str(error).strip().splitlines()[-1]})") from error
    _check_usable(path, calibration)
    return calibration


# What a rig can be: a focal length in pixels and a baseline in metres within these, every matrix finite.
FX_RANGE = (1e-3, 1e6)
BASELINE_RANGE = (1e-4, 1e3)


def _check_usable(path: Path, c: StereoCalibration) -> None:
    """CalibrationError naming the file for a rig no depth can come from (zero, negative, infinite, absurd)."""
    if c.p1 is None or c.p2 is None:
        raise CalibrationError(f"{path}: no rectified projections (P1, P2)")
    fx = float(c.p1[0, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        baseline = float(-c.p2[0, 3] / c.p2[0, 0])
    if not FX_RANGE[0] <= fx <= FX_RANGE[1]:
        raise CalibrationError(f"{path}: fx ({fx:g}) must be a focal length in pixels, {FX_RANGE[0]:g} to {FX_RANGE[1]:g}")
    if not BASELINE_RANGE[0] <= baseline <= BASELINE_RANGE[1]:
        raise CalibrationError(f"{path}: the baseline ({baseline:g} m) must be {BASELINE_RANGE[0]:g} to {BASELINE_RANGE[1]:g} m "
                               "(the right camera to the right of the left one)")
    matrices = [getattr(c, name) for name in ("k1", "d1", "k2", "d2", "r", "t", "r1", "r2", "p1", "p2", "q")]
    if not all(np.isfinite(np.asarray(m, np.float64)).all() for m in matrices if m is not None):
        raise CalibrationError(f"{path}: a matrix holds a non-finite number")
    if c.image_size is not None and min(c.image_size) < 1:
        raise CalibrationError(f"{path}: the image size {c.image_size[0]}x{c.image_size[1]} is not a size")


def _read_any(path: Path) -> StereoCalibration:
    text = path.read_text(errors="replace")
    if re.search(r"^\s*P_rect_02\s*:", text, re.MULTILINE) or re.search(r"^\s*K_02\s*:", text, re.MULTILINE):
        return _load_kitti(path, text)
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise CalibrationError(f"{path}: not valid JSON ({error})") from error
        if not isinstance(data, dict):
            raise CalibrationError(f"{path}: a JSON calibration is an object with fx and baseline, got {type(data).__name__}")
        return _minimal(path, data)
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not storage.isOpened():
        raise CalibrationError(f"{path}: not an OpenCV FileStorage file, a KITTI calib_cam_to_cam.txt or a JSON calibration")
    try:
        if not storage.getNode("P1").empty() or not storage.getNode("M1").empty():
            return _load_opencv(path, storage)
        data = {key: storage.getNode(key).real() for key in ("fx", "baseline", "cx", "cy", "width", "height")
                if not storage.getNode(key).empty()}
        return _minimal(path, data)
    finally:
        storage.release()


def _load_opencv(path: Path, storage) -> StereoCalibration:
    values = {}
    for key, name in zip(_MATRICES, _FIELDS):
        node = storage.getNode(key)
        if node.empty():
            raise CalibrationError(f"{path}: missing key {key!r} (needs {', '.join(_MATRICES)}, image_width, image_height)")
        values[name] = node.mat()
    for key in ("image_width", "image_height"):
        if storage.getNode(key).empty():
            raise CalibrationError(f"{path}: missing key {key!r}")
    size = (int(storage.getNode("image_width").real()), int(storage.getNode("image_height").real()))
    rms_node = storage.getNode("rms")
    rms = None if rms_node.empty() or rms_node.real() < 0 else float(rms_node.real())
    calibration = StereoCalibration(size, **values, rms=rms, source=str(path))
    _check_shapes(path, calibration)
    return calibration


def _check_shapes(path: Path, c: StereoCalibration) -> None:
    expected = {"k1": (3, 3), "k2": (3, 3), "r": (3, 3), "r1": (3, 3), "r2": (3, 3), "p1": (3, 4), "p2": (3, 4), "q": (4, 4)}
    for name, shape in expected.items():
        value = getattr(c, name)
        if value is not None and value.shape != shape:
            raise CalibrationError(f"{path}: {name.upper()} is {value.shape[0]}x{value.shape[1] if value.ndim > 1 else 1}, expected {shape[0]}x{shape[1]}")
    if c.p2 is not None and not c.p2[0, 3] < 0:
        raise CalibrationError(f"{path}: P2[0,3] must be -fx * baseline < 0 (the right camera to the right of the left one)")


def _minimal(path: Path, data: dict) -> StereoCalibration:
    for key in ("fx", "baseline"):
        if key not in data:
            raise CalibrationError(f"{path}: missing key {key!r} (a minimal calibration needs fx and baseline, in pixels and metres)")
    for key, value in data.items():
        if key in ("fx", "baseline", "cx", "cy", "width", "height") and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise CalibrationError(f"{path}: {key} must be a number, got {value!r}")
    for key in ("width", "height"):
        if key in data and (data[key] != int(data[key]) or data[key] < 1):
            raise CalibrationError(f"{path}: {key} must be a whole number of pixels, got {data[key]!r}")
    fx, baseline = float(data["fx"]), float(data["baseline"])
    if not (fx > 0 and baseline > 0):
        raise CalibrationError(f"{path}: fx ({fx}) and baseline ({baseline}) must be positive")
    size = (int(data["width"]), int(data["height"])) if "width" in data and "height" in data else None
    cx = float(data.get("cx", (size[0] - 1) / 2 if size else 0.0))
    cy = float(data.get("cy", (size[1] - 1) / 2 if size else 0.0))
    p1 = np.array([[fx, 0, cx, 0], [0, fx, cy, 0], [0, 0, 1, 0]], np.float64)
    p2 = p1.copy()
    p2[0, 3] = -fx * baseline
    return StereoCalibration(size, p1=p1, p2=p2, q=reprojection_matrix(fx, cx, cy, baseline), source=str(path), rectified=True)


def _load_kitti(path: Path, text: str) -> StereoCalibration:
    values = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        try:
            values[key.strip()] = np.array([float(v) for v in rest.split()], np.float64)
        except ValueError:
            continue  # calib_time and other text fields

    def need(key: str, count: int) -> np.ndarray:
        if key not in values:
            raise CalibrationError(f"{path}: missing key {key!r} (KITTI calib_cam_to_cam.txt, cameras 02 and 03)")
        if values[key].size != count:
            raise CalibrationError(f"{path}: {key} has {values[key].size} numbers, expected {count}")
        return values[key]

    p1, p2 = need("P_rect_02", 12).reshape(3, 4), need("P_rect_03", 12).reshape(3, 4)
    # KITTI's P_rect_0x put the rectified camera 0 at the origin: the 02-03 baseline is their difference.
    baseline = (p1[0, 3] - p2[0, 3]) / p1[0, 0]
    fx, cx, cy = p1[0, 0], p1[0, 2], p1[1, 2]
    p1_left = np.array([[fx, 0, cx, 0], [0, p1[1, 1], cy, 0], [0, 0, 1, 0]], np.float64)
    p2_left = p1_left.copy()
    p2_left[0, 3] = -fx * baseline
    with np.errstate(divide="ignore"):  # a zero baseline is refused once loaded, naming the file
        q = reprojection_matrix(fx, cx, cy, baseline)
    size = tuple(int(v) for v in need("S_rect_02", 2))
    raw = all(k in values for k in ("K_02", "D_02", "R_rect_02", "K_03", "D_03", "R_rect_03", "S_02"))
    if not raw:
        return StereoCalibration(size, p1=p1_left, p2=p2_left, q=q, source=str(path), rectified=True)
    raw_size = tuple(int(v) for v in need("S_02", 2))
    return StereoCalibration(raw_size, k1=need("K_02", 9).reshape(3, 3), d1=need("D_02", 5), k2=need("K_03", 9).reshape(3, 3),
                             d2=need("D_03", 5), r1=need("R_rect_02", 9).reshape(3, 3), r2=need("R_rect_03", 9).reshape(3, 3),
                             p1=p1_left, p2=p2_left, q=q, source=str(path), rectified_size=size)
