"""A picture a person reads at a glance: left image, RecSM, ground truth and SGBM side by side,
one row per chosen frame, every disparity on the same colour scale (holes black)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from recsm.data.synthetic import StereoClip


def _colourise(disparity: np.ndarray, top: float) -> np.ndarray:
    scaled = np.clip(np.nan_to_num(disparity) / max(top, 1e-6) * 255.0, 0, 255).astype(np.uint8)
    rgb = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)[..., ::-1]
    return np.where((np.nan_to_num(disparity) > 0)[..., None], rgb, 0).astype(np.uint8)


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    tile = np.ascontiguousarray(tile)
    scale = max(0.4, tile.shape[1] / 900)
    cv2.putText(tile, text, (8, int(24 * scale + 6)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(tile, text, (8, int(24 * scale + 6)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def comparison_figure(clip: StereoClip, recsm: np.ndarray, sgbm: np.ndarray, path: str | os.PathLike,
                      frames: tuple[int, ...] | None = None, recsm_name: str = "RecSM", scores: dict | None = None) -> Path:
    """Write the figure as PNG (whole: temporary name, then rename). scores: {method: [d1 per frame]}."""
    frames = frames if frames is not None else (0, len(clip) - 1)
    top = float(np.nanmax(clip.disparity[list(frames)])) * 1.1
    rows = []
    for index in frames:
        gt = np.where(clip.valid[index], clip.disparity[index], 0)
        d1 = (lambda name: f" D1 {100 * scores[name][index]:.1f}%" if scores and name in scores else "")
        tiles = [_label(clip.left[index], f"left, frame {index}"),
                 _label(_colourise(recsm[index], top), f"{recsm_name}{d1('recsm')}"),
                 _label(_colourise(gt, top), "ground truth"),
                 _label(_colourise(sgbm[index], top), f"StereoSGBM{d1('sgbm')}")]
        rows.append(np.concatenate(tiles, axis=1))
    image = np.concatenate(rows, axis=0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write the figure")
    os.replace(tmp, path)
    return path
