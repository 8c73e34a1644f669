"""What a frame must be before it reaches a graph: HxWx3 RGB, uint8 or float32 in 0..255; grey frames noticed."""

from __future__ import annotations

import numpy as np


def check_frame(frame, name: str) -> np.ndarray:
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{name} frame must be a numpy array, got {type(frame).__name__}")
    if frame.size == 0:
        raise ValueError(f"{name} frame is empty (shape {frame.shape})")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"{name} frame must be HxWx3 RGB, got shape {frame.shape}")
    if frame.dtype == np.uint8:
        return frame
    if frame.dtype == np.float32:
        if not np.all(np.isfinite(frame)):
            raise ValueError(f"{name} frame contains non-finite values")
        brightest, darkest = float(frame.max()), float(frame.min())
        if 0 < brightest <= 1.0:  # a 0..1 image read as 0..255 is a black frame to the model
            raise ValueError(f"{name} frame is float32 with values up to {brightest:.3g}: frames are 0..255; "
                             "scale a 0..1 image by 255 first")
        if brightest > 255 or darkest < 0:
            raise ValueError(f"{name} frame is float32 with values from {darkest:.4g} to {brightest:.4g}: frames are 0..255; "
                             "clip or rescale it first")
        return frame
    raise ValueError(f"{name} frame must be uint8 or float32 (0..255), got {frame.dtype}")


GRAYSCALE_WARNING = ("grayscale frames (the three colour channels are equal): the model was trained on colour "
                     "and is less accurate on grey images")


def is_grayscale(frame: np.ndarray) -> bool:
    sample = frame[::4, ::4]
    return bool(np.array_equal(sample[..., 0], sample[..., 1]) and np.array_equal(sample[..., 1], sample[..., 2]))
