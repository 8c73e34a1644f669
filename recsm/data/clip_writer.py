"""Write a stereo clip to disk: KITTI-like folders and a side-by-side video."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from recsm_export.files.disparity_io import write_kitti_png
from .synthetic import StereoClip

# Lossless, so a clip read back from video gives the exact pixels it was generated with.
VIDEO_CODECS = {".mkv": "FFV1", ".avi": "MJPG", ".mp4": "mp4v"}


def write_clip_folders(clip: StereoClip, out_dir: str | os.PathLike, images: bool = True) -> Path:
    """out_dir/left/000000.png, right/…, disp/… (KITTI 16-bit, occluded = 0). Returns out_dir.

    images=False writes only disp/ (when the frames go into a video instead)."""
    out = Path(out_dir)
    for name in ("left", "right", "disp") if images else ("disp",):
        (out / name).mkdir(parents=True, exist_ok=True)
    for index in range(len(clip)):
        name = f"{index:06d}.png"
        if images:
            cv2.imwrite(str(out / "left" / name), cv2.cvtColor(clip.left[index], cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(out / "right" / name), cv2.cvtColor(clip.right[index], cv2.COLOR_RGB2BGR))
        write_kitti_png(out / "disp" / name, clip.disparity[index], clip.valid[index])
    return out


def write_side_by_side_video(clip: StereoClip, path: str | os.PathLike, fps: float = 10.0) -> Path:
    """Left | right in one frame of width 2W. The codec follows the extension (.mkv: lossless FFV1)."""
    path = Path(path)
    codec = VIDEO_CODECS.get(path.suffix.lower())
    if codec is None:
        raise ValueError(f"{path}: unsupported video extension; use one of {', '.join(VIDEO_CODECS)}")
    n, h, w, _ = clip.left.shape
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, (2 * w, h))
    if not writer.isOpened():
        raise OSError(f"{path}: OpenCV cannot open a {codec} video writer")
    try:
        for left, right in zip(clip.left, clip.right):
            writer.write(cv2.cvtColor(np.concatenate([left, right], axis=1), cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
    return path
