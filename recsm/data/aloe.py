"""The Aloe clip: a real stereo pair turned into a 30-frame video with exact ground truth.

Middlebury 2006 "Aloe" (1282x1110, 8-bit ground truth in pixels, 0 = unknown), as OpenCV ships it
in its sample data (Debian `opencv-doc`, examples/data/aloeL.jpg, aloeR.jpg, aloeGT.png). The
protocol (a camera panning, then approaching the scene) is fixed so that anyone gets the same
frames:

1. halve everything: images with INTER_AREA to 641x555, ground truth with INTER_NEAREST to the
   same size, then divided by 2;
2. frames 0-14 (pan): a 384x512 window at x0 = round(i (w0 - 512) / 14), y0 = round(i (h0 - 384) / 28);
3. frames 15-29 (zoom): s = 1 + 0.15 (i - 14) / 15, a round(512/s) x round(384/s) window centred
   at ((w0 - cw) // 2, (h0 - ch) // 2), resized back to 384x512 with INTER_LINEAR; ground truth
   with INTER_NEAREST, multiplied by 512 / cw.

Evaluation data only: never trained on, never a texture (`texture_bank.py` refuses its views).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from .synthetic import StereoClip

ALOE_FILES = ("aloeL.jpg", "aloeR.jpg", "aloeGT.png")
CLIP_HEIGHT, CLIP_WIDTH, CLIP_FRAMES = 384, 512, 30
PAN_FRAMES = 15
# Where the pair is found without being told: OpenCV's sample data as Debian installs it.
DEFAULT_ALOE_FOLDERS = (Path("/usr/share/doc/opencv-doc/examples/data"),)


def find_aloe(folder: str | os.PathLike | None = None) -> Path:
    """The folder holding aloeL.jpg, aloeR.jpg and aloeGT.png: `folder`, or OpenCV's sample data."""
    candidates = [Path(folder)] if folder else list(DEFAULT_ALOE_FOLDERS)
    for candidate in candidates:
        if all((candidate / name).is_file() for name in ALOE_FILES):
            return candidate
    where = ", ".join(map(str, candidates))
    raise FileNotFoundError(f"no Aloe pair ({', '.join(ALOE_FILES)}) in {where}; install opencv-doc or pass --aloe DIR")


def load_aloe_pair(folder: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left RGB uint8, right RGB uint8, ground truth float32 px, 0 = unknown) at full size."""
    folder = Path(folder)
    left = cv2.imread(str(folder / "aloeL.jpg"), cv2.IMREAD_COLOR)
    right = cv2.imread(str(folder / "aloeR.jpg"), cv2.IMREAD_COLOR)
    gt = cv2.imread(str(folder / "aloeGT.png"), cv2.IMREAD_GRAYSCALE)
    for name, image in zip(ALOE_FILES, (left, right, gt)):
        if image is None:
            raise ValueError(f"{folder / name}: missing or unreadable")
    if left.shape != right.shape or left.shape[:2] != gt.shape:
        raise ValueError(f"{folder}: Aloe views and ground truth differ in size ({left.shape}, {right.shape}, {gt.shape})")
    return cv2.cvtColor(left, cv2.COLOR_BGR2RGB), cv2.cvtColor(right, cv2.COLOR_BGR2RGB), gt.astype(np.float32)


def video_from_pair(left: np.ndarray, right: np.ndarray, gt: np.ndarray, seed: int = -1) -> StereoClip:
    """The protocol's 30 frames of 384x512 from a full-size pair and its ground truth (px, 0 = unknown)."""
    h, w = gt.shape
    half = (round(w / 2), round(h / 2))  # cv2 rounds 1282x1110 to 641x555
    left = cv2.resize(left, half, interpolation=cv2.INTER_AREA)
    right = cv2.resize(right, half, interpolation=cv2.INTER_AREA)
    gt = cv2.resize(gt, half, interpolation=cv2.INTER_NEAREST) / 2.0
    h0, w0 = gt.shape
    if h0 < CLIP_HEIGHT or w0 < CLIP_WIDTH:
        raise ValueError(f"pair too small for the protocol: {w}x{h} halves to {w0}x{h0} < {CLIP_WIDTH}x{CLIP_HEIGHT}")
    lefts, rights, disps = [], [], []
    for i in range(CLIP_FRAMES):
        if i < PAN_FRAMES:
            x0, y0 = round(i * (w0 - CLIP_WIDTH) / 14), round(i * (h0 - CLIP_HEIGHT) / 28)
            window = (slice(y0, y0 + CLIP_HEIGHT), slice(x0, x0 + CLIP_WIDTH))
            lefts.append(left[window])
            rights.append(right[window])
            disps.append(gt[window])
        else:
            s = 1 + 0.15 * (i - 14) / 15
            cw, ch = round(CLIP_WIDTH / s), round(CLIP_HEIGHT / s)
            x0, y0 = (w0 - cw) // 2, (h0 - ch) // 2
            window = (slice(y0, y0 + ch), slice(x0, x0 + cw))
            size = (CLIP_WIDTH, CLIP_HEIGHT)
            lefts.append(cv2.resize(left[window], size, interpolation=cv2.INTER_LINEAR))
            rights.append(cv2.resize(right[window], size, interpolation=cv2.INTER_LINEAR))
            disps.append(cv2.resize(gt[window], size, interpolation=cv2.INTER_NEAREST) * (CLIP_WIDTH / cw))
    disparity = np.stack(disps).astype(np.float32)
    return StereoClip(left=np.stack(lefts), right=np.stack(rights), disparity=disparity, valid=disparity > 0, seed=seed,
                      meta={"name": "aloe", "protocol": "../shared/data/aloe/README.md", "frames": CLIP_FRAMES})


def aloe_clip(folder: str | os.PathLike | None = None) -> StereoClip:
    """The Aloe evaluation clip, from `folder` or OpenCV's sample data."""
    return video_from_pair(*load_aloe_pair(find_aloe(folder)))
