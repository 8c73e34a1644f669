"""Metric depth and point clouds from a rectified left-view disparity. numpy only.

    depth = depth_from_disparity(disp, fx, baseline)        # metres, 0 where unknown
    points, colours = point_cloud(disp, q=Q, colours=left)  # Nx3 metres in the left camera's frame
    write_ply("frame.ply", points, colours)

Every bundle carries a verbatim copy (recsm_depth.py) beside runner.py, so an application that
embeds the runner gets metres without the toolkit. Depth is fx * baseline / disparity (fx in pixels
of the rectified image, baseline in metres); a disparity at or below `min_disparity`, or not finite,
has no depth and gives 0 (never infinity): the 16-bit PNG convention, 0 = invalid.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

MIN_DISPARITY = 1e-3  # px: below this a point is at infinity as far as a stereo rig can tell


def valid_disparity(disparity: np.ndarray, min_disparity: float = MIN_DISPARITY) -> np.ndarray:
    d = np.asarray(disparity)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > min_disparity)


def depth_from_disparity(disparity: np.ndarray, fx: float, baseline: float, min_disparity: float = MIN_DISPARITY) -> np.ndarray:
    """HxW disparity (px) -> HxW float32 depth in the baseline's unit (metres), 0 where invalid."""
    if not (np.isfinite(fx) and fx > 0 and np.isfinite(baseline) and baseline > 0):
        raise ValueError(f"fx ({fx}) and baseline ({baseline}) must be positive")
    d = np.asarray(disparity, dtype=np.float32)
    valid = valid_disparity(d, min_disparity)
    depth = np.zeros(d.shape, np.float32)
    depth[valid] = np.float32(fx * baseline) / d[valid]
    return depth


def depth_png_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """Depth in metres -> uint16 millimetres, 0 = invalid; beyond 65.535 m is clipped there."""
    mm = np.rint(np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0, posinf=0.0) * 1000.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def reprojection_matrix(fx: float, cx: float, cy: float, baseline: float, fy: float | None = None) -> np.ndarray:
    """OpenCV's Q (stereoRectify) for a rectified pair with equal principal points: [x, y, d, 1] -> [X, Y, Z, W]."""
    fy = fx if fy is None else fy
    return np.array([[1, 0, 0, -cx], [0, fx / fy, 0, -cy * fx / fy], [0, 0, 0, fx], [0, 0, 1 / baseline, 0]], np.float64)


def point_cloud(disparity: np.ndarray, q: np.ndarray | None = None, *, fx: float | None = None, cx: float | None = None,
                cy: float | None = None, baseline: float | None = None, colours: np.ndarray | None = None,
                min_disparity: float = MIN_DISPARITY, stride: int = 1):
    """Valid pixels -> (points Nx3 float32, colours Nx3 uint8 or None), in the rectified left camera's frame.

    Give OpenCV's 4x4 Q, or fx, cx, cy and baseline. colours: the HxWx3 left image (RGB).
    stride > 1 keeps every stride-th pixel in each direction (a lighter cloud)."""
    d = np.asarray(disparity)
    if d.ndim != 2:
        raise ValueError(f"disparity must be HxW, got shape {d.shape}")
    if q is None:
        if None in (fx, cx, cy, baseline):
            raise ValueError("point_cloud needs Q, or fx, cx, cy and baseline")
        q = reprojection_matrix(fx, cx, cy, baseline)
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4, 4):
        raise ValueError(f"Q must be 4x4, got {q.shape}")
    d = d[::stride, ::stride]
    valid = valid_disparity(d, min_disparity)
    # Q @ [x, y, d, 1] over the valid pixels alone, a row at a time and only Q's non-zero terms (most are zero): a
    # tenth of the time of a full pixel grid through a matrix product, which a live node pays on every frame.
    flat = np.flatnonzero(valid)  # row-major, as a boolean index walks them
    index = flat.astype(np.float64)
    row_of = np.floor(index / d.shape[1])  # exact: far below 2**53
    pixel = ((index - row_of * d.shape[1]) * stride, row_of * stride, d.ravel()[flat].astype(np.float64))
    rows = []
    for i in range(4):
        row = np.full(len(pixel[2]), q[i, 3])
        for j in range(3):
            if q[i, j] != 0:
                row += q[i, j] * pixel[j]
        rows.append(row)
    w = rows[3]
    keep = np.isfinite(w) & (np.abs(w) > 1e-12)
    if not keep.all():
        rows, w = [row[keep] for row in rows], w[keep]
    points = np.empty((len(w), 3), np.float32)
    for i in range(3):
        points[:, i] = rows[i] / w
    if colours is None:
        return points, None
    image = np.asarray(colours)
    if image.shape[:2] != disparity.shape or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"colours must be HxWx3 like the disparity {disparity.shape}, got {image.shape}")
    rgb = np.take(np.ascontiguousarray(image[::stride, ::stride]).reshape(-1, 3), flat, axis=0)
    if not keep.all():
        rgb = rgb[keep]
    return points, rgb if rgb.dtype == np.uint8 else np.clip(rgb, 0, 255).astype(np.uint8)


def ply_bytes(points: np.ndarray, colours: np.ndarray | None = None) -> bytes:
    """Binary little-endian PLY (x, y, z float32; red, green, blue uint8) of the points."""
    points = np.ascontiguousarray(points, dtype="<f4")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be Nx3, got {points.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colours is not None:
        if len(colours) != len(points):
            raise ValueError(f"{len(colours)} colours for {len(points)} points")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(len(points), dtype=fields)
    rows["x"], rows["y"], rows["z"] = points[:, 0], points[:, 1], points[:, 2]
    if colours is not None:
        rows["red"], rows["green"], rows["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    kinds = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(points)}"]
    header += [f"property {kinds[kind]} {name}" for name, kind in fields] + ["end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + rows.tobytes()


def write_ply(path: str | os.PathLike, points: np.ndarray, colours: np.ndarray | None = None) -> Path:
    """ply_bytes written whole: a temporary name, flushed and fsynced, then a rename."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.partial")
    with open(temporary, "wb") as f:
        f.write(ply_bytes(points, colours))
        f.flush()
        os.fsync(f.fileno())
    os.replace(temporary, path)
    return path
