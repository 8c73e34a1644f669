"""Training batches from generated clips: a cached pool of clips, random crops and start frames.

The pool mixes the road-scene generator (`data/synthetic.py`) with the flying-objects generator
(`data/flying.py`, real photographs as textures) as `DataMix` says. At sampling time each
sequence gets a stereo rig of its own (`data/sensor_effects.py`: per-view exposure, colour, blur,
vignetting, noise, JPEG) and a share of sequences repeat one frame (a still scene, where only the
sensor noise changes), so the recursion learns to settle instead of flicker.
"""

from __future__ import annotations

import hashlib
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from recsm.data.sensor_effects import capture, draw_rig
from recsm.data.synthetic import StereoClip, generate_clip, is_held_out_seed

_BANKS: dict[str, object] = {}  # texture banks loaded once per (worker) process


@dataclass(frozen=True)
class DataMix:
    flying_fraction: float = 0.0  # share of the pool drawn by the flying-objects generator
    texture_bank: str | None = None  # folder with bank.json (data/texture_bank.py); needed when flying_fraction > 0
    camera_effects: bool = False  # per-view camera realism at sampling time (else a plain per-view gain jitter)
    static_probability: float = 0.0  # sequences that repeat one frame
    road_photo_fraction: float = 0.0  # share of the road clips whose surfaces are half photographs (needs the bank)

    def __post_init__(self) -> None:
        if not 0.0 <= self.flying_fraction <= 1.0:
            raise ValueError(f"flying_fraction must be in [0, 1], got {self.flying_fraction}")
        if not 0.0 <= self.static_probability <= 1.0:
            raise ValueError(f"static_probability must be in [0, 1], got {self.static_probability}")
        if not 0.0 <= self.road_photo_fraction <= 1.0:
            raise ValueError(f"road_photo_fraction must be in [0, 1], got {self.road_photo_fraction}")
        if self.flying_fraction > 0 and not self.texture_bank:
            raise ValueError("the flying-objects generator needs a texture bank (--texture-bank DIR)")
        if self.road_photo_fraction > 0 and not self.texture_bank:
            raise ValueError("photographs on road clips need a texture bank (--texture-bank DIR)")


@dataclass
class Sequence:
    """Batch of L consecutive frames, time-major: left/right [L,B,3,h,w] float 0..255, disparity/valid [L,B,1,h,w]."""

    left: torch.Tensor
    right: torch.Tensor
    disparity: torch.Tensor
    valid: torch.Tensor
    context: torch.Tensor | None = None  # [B,1,h,w] previous-frame disparity given by the data (KITTI's disp_pre)
    still: torch.Tensor | None = None  # [B] bool: the sequence repeats one scene (only the sensor noise changes)


def training_seeds(count: int, base_seed: int) -> list[int]:
    """Deterministic training seeds that never include an evaluation or validation seed."""
    seeds, candidate = [], base_seed * 100_003 + 17
    while len(seeds) < count:
        if not is_held_out_seed(candidate):
            seeds.append(candidate)
        candidate += 1
    return seeds


def _bank(folder: str):
    from recsm.data.texture_bank import TextureBank

    if folder not in _BANKS:
        _BANKS[folder] = TextureBank.load(folder)
    return _BANKS[folder]


def _generate_cached(args) -> Path:
    kind, seed, height, width, frames, cache_dir, bank_folder, bank_tag = args
    prefix = {"road": "clip", "road_photo": f"roadphoto{bank_tag}", "flying": f"flying{bank_tag}"}[kind]
    path = Path(cache_dir) / f"{prefix}_{seed}_{height}x{width}x{frames}.npz"
    if not path.exists():
        if kind == "road":
            clip = generate_clip(seed, height, width, frames)
        elif kind == "road_photo":
            clip = generate_clip(seed, height, width, frames, bank=_bank(bank_folder))
        else:
            from recsm.data.flying import generate_flying_clip

            clip = generate_flying_clip(seed, height, width, frames, _bank(bank_folder))
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez(tmp, left=clip.left, right=clip.right, disparity=clip.disparity, valid=clip.valid)
        tmp.rename(path)
    return path


class SyntheticSource:
    def __init__(self, clips: int, height: int, width: int, frames: int, cache_dir: str | Path, base_seed: int = 0, workers: int = 2,
                 mix: DataMix = DataMix()):
        self.cache_dir = Path(cache_dir)
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.mix = mix
        flying = round(clips * mix.flying_fraction)
        road_photo = round((clips - flying) * mix.road_photo_fraction)
        bank_tag = ""
        if flying or road_photo:
            manifest = Path(mix.texture_bank) / "bank.json"
            if not manifest.is_file():
                raise FileNotFoundError(f"{mix.texture_bank}: not a texture bank (no bank.json)")
            bank_tag = hashlib.sha256(manifest.read_bytes()).hexdigest()[:8]  # a rebuilt bank gets new clips
        # Flying clips draw from their own seed series, so road and flying pools never share a seed's scene.
        road_seeds = training_seeds(clips - flying, base_seed)
        jobs = [("road_photo" if i < road_photo else "road", s, height, width, frames, self.cache_dir, mix.texture_bank, bank_tag)
                for i, s in enumerate(road_seeds)]
        jobs += [("flying", s, height, width, frames, self.cache_dir, mix.texture_bank, bank_tag)
                 for s in training_seeds(flying, base_seed + 5000)]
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
        lefts, rights, disps, valids, stills = [], [], [], [], []
        for _ in range(batch):
            clip = self.clips[rng.integers(len(self.clips))]
            n, h, w = clip.disparity.shape
            if ch > h or cw > w or length > n:
                raise ValueError(f"crop {ch}x{cw} x {length} frames does not fit clips of {h}x{w} x {n}")
            t0 = rng.integers(0, n - length + 1)
            y0, x0 = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
            still = self.mix.static_probability > 0 and rng.random() < self.mix.static_probability
            stills.append(still)
            times = np.full(length, t0) if still else np.arange(t0, t0 + length)
            window = (times, slice(y0, y0 + ch), slice(x0, x0 + cw))
            if self.mix.camera_effects:
                left_sensor, right_sensor = draw_rig(rng)
                lefts.append(np.stack([capture(f, left_sensor, rng) for f in clip.left[window]]).astype(np.float32))
                rights.append(np.stack([capture(f, right_sensor, rng) for f in clip.right[window]]).astype(np.float32))
            else:
                gain = rng.uniform(0.8, 1.2, size=(2, 1, 1, 1, 3))  # per-view photometric jitter
                lefts.append(np.clip(clip.left[window] * gain[0], 0, 255))
                rights.append(np.clip(clip.right[window] * gain[1], 0, 255))
            disps.append(clip.disparity[window])
            # A left pixel whose match lies left of the crop cannot be found in it: not valid (supervised only
            # with --occluded-weight, as the band at an image's left border).
            inside_crop = np.arange(cw, dtype=np.float32)[None, None, :] - clip.disparity[window] >= 0
            valids.append(clip.valid[window] & inside_crop)

        def stack(arrays, channels_last: bool):
            t = torch.from_numpy(np.stack(arrays, axis=1).astype(np.float32 if channels_last or arrays[0].dtype != bool else bool))
            return t.permute(0, 1, 4, 2, 3).contiguous() if channels_last else t.unsqueeze(2)

        return Sequence(stack(lefts, True), stack(rights, True), stack(disps, False), stack(valids, False),
                        still=torch.tensor(stills, dtype=torch.bool))
