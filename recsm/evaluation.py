"""Closed-loop evaluation of a torch RecSM on stereo clips, as deployed: the keyframe path on
frame 0, then the step model fed its own previous output."""

from __future__ import annotations

import numpy as np
import torch

from . import metrics
from .data.synthetic import StereoClip
from .model import RecSM


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """HxWx3 uint8 RGB -> [1,3,H,W] float32 0..255."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).unsqueeze(0).float()


@torch.no_grad()
def run_closed_loop(model: RecSM, clip: StereoClip, k: int | None = None) -> np.ndarray:
    """-> [N,H,W] float32 predictions."""
    model.eval()
    predictions, previous = [], None
    for left, right in zip(clip.left, clip.right):
        l, r = to_tensor(left), to_tensor(right)
        previous = model.keyframe(l, r) if previous is None else model(l, r, previous, k=k)
        predictions.append(previous[0, 0].numpy())
    return np.stack(predictions)


def sequence_metrics(predictions: np.ndarray, clip: StereoClip) -> dict:
    """Per-frame EPE/D1/bad-3/density and TEPE (from frame 1), plus their means."""
    frames = []
    for index in range(len(clip)):
        row = metrics.frame_metrics(predictions[index], clip.disparity[index], clip.valid[index])
        if index > 0:
            row["tepe"] = metrics.tepe(
                predictions[index - 1], predictions[index], clip.disparity[index - 1], clip.disparity[index],
                clip.valid[index - 1], clip.valid[index],
            )
        frames.append(row)
    keys = frames[0].keys() | {"tepe"}
    mean = {key: float(np.nanmean([f[key] for f in frames if key in f])) for key in sorted(keys)}
    return {"frames": frames, "mean": mean}
