"""Training batches from generated clips: a cached pool of clips, random crops and start frames."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..data.synthetic import StereoClip, generate_clip, is_held_out_seed


@dataclass
class Sequence:
    """Batch of L consecutive frames, time-major: left/right [L,B,3,h,w] float 0..255, disparity/valid [L,B,1,h,w]."""

    left: torch.Tensor
    right: torch.Tensor
    disparity: torch.Tensor
    valid: torch.Tensor
    context: torch.Tensor | None = None  # [B,1,h,w] previous-frame disparity given by the data (KITTI's disp_pre)


def training_seeds(count: int, base_seed: int) -> list[int]:
    """Deterministic training seeds that never include an evaluation or validation seed."""
    seeds, candidate = [], base_seed * 100_003 + 17
    while len(seeds) < count:
        if not is_held_out_seed(candidate):
            seeds.append(candidate)
        candidate += 1
    return seeds


def _generate_cached(args) -> Path:
    seed, height, width, frames, cache_dir = args
    path = Path(cache_dir) / f"clip_{seed}_{height}x{width}x{frames}.npz"
    if not path.exists():
        clip = generate_clip(seed, height, width, frames)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, left=clip.left, right=clip.right, disparity=clip.disparity, valid=clip.valid)
        tmp.rename(path)
    return path


class SyntheticSource:
    def __init__(self, clips: int, height: int, width: int, frames: int, cache_dir: str | Path, base_seed: int = 0, workers: int = 2):
        self.cache_dir = Path(cache_dir)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        jobs = [(s, height, width, frames, self.cache_dir) for s in training_seeds(clips, base_seed)]
        if workers > 1:
            with ProcessPoolExecutor(workers) as pool:
                paths = list(pool.map(_generate_cached, jobs))
        else:
            paths = [_generate_cached(j) for j in jobs]
        self.clips = []
        for path in paths:
            with np.load(path) as data:
                self.clips.append(StereoClip(data["left"], data["right"], data["disparity"], data["valid"], seed=-1))

    def sample(self, rng: np.random.Generator, batch: int, crop: tuple[int, int], length: int) -> Sequence:
        ch, cw = crop
        lefts, rights, disps, valids = [], [], [], []
        for _ in range(batch):
            clip = self.clips[rng.integers(len(self.clips))]
            n, h, w = clip.disparity.shape
            if ch > h or cw > w or length > n:
                raise ValueError(f"crop {ch}x{cw} x {length} frames does not fit clips of {h}x{w} x {n}")
            t0 = rng.integers(0, n - length + 1)
            y0, x0 = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
            window = (slice(t0, t0 + length), slice(y0, y0 + ch), slice(x0, x0 + cw))
            gain = rng.uniform(0.8, 1.2, size=(2, 1, 1, 1, 3))  # per-view photometric jitter
            lefts.append(np.clip(clip.left[window] * gain[0], 0, 255))
            rights.append(np.clip(clip.right[window] * gain[1], 0, 255))
            disps.append(clip.disparity[window])
            valids.append(clip.valid[window])

        def stack(arrays, channels_last: bool):
            t = torch.from_numpy(np.stack(arrays, axis=1).astype(np.float32 if channels_last or arrays[0].dtype != bool else bool))
            return t.permute(0, 1, 4, 2, 3).contiguous() if channels_last else t.unsqueeze(2)

        return Sequence(stack(lefts, True), stack(rights, True), stack(disps, False), stack(valids, False))
