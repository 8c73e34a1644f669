"""Comparing checkpoints on held-out generated dev clips: the data a training decision is made on.

Real stereo pairs are evaluation data only, so what a run is judged by before it ships is generated:
flying-objects clips textured with photographs and seen through a drawn camera rig (the stand-in for
real imagery) and road clips as `recsm-eval` generates them (the old domain, where a wrong match of a
periodic wall shows). Their seeds are reserved (`data/synthetic.DEV_SEEDS`): training never draws them.

Single clips swing by several D1 points between two checkpoints, so a few clips decide nothing. The
comparison runs many short clips and reports each checkpoint's difference to the first *paired* by
clip, with its standard error: a difference within about two standard errors is not a difference.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .data.camera import capture, draw_rig
from .data.flying import generate_flying_clip
from .data.synthetic import DEV_FLYING_SEEDS, DEV_ROAD_SEEDS, StereoClip, generate_clip
from .data.texture_bank import TextureBank
from .evaluation import run_closed_loop
from .metrics import d1
from .model import RecSM
from .stability import perturbation_growth, static_convergence


@dataclass(frozen=True)
class DevSetConfig:
    flying_clips: int = 160
    road_clips: int = 48
    frames: int = 10
    height: int = 160
    width: int = 384
    stability_clips: int = 8  # flying clips also measured for a still frame and a perturbed seed
    camera_effects: bool = True  # a camera rig drawn per flying clip (from its seed), as in training

    def __post_init__(self) -> None:
        if self.flying_clips < 0 or self.road_clips < 0 or self.flying_clips + self.road_clips == 0:
            raise ValueError(f"the dev set needs at least one clip, got {self.flying_clips} flying and {self.road_clips} road")
        if self.flying_clips > len(DEV_FLYING_SEEDS) or self.road_clips > len(DEV_ROAD_SEEDS):
            raise ValueError(f"at most {len(DEV_FLYING_SEEDS)} flying and {len(DEV_ROAD_SEEDS)} road dev clips are reserved")
        if self.frames < 2:
            raise ValueError(f"a closed loop needs at least 2 frames, got {self.frames}")
        if not 0 <= self.stability_clips <= self.flying_clips:
            raise ValueError(f"stability_clips must lie in 0..flying_clips ({self.flying_clips}), got {self.stability_clips}")


@dataclass
class DevClips:
    flying: list[StereoClip]
    road: list[StereoClip]


def with_camera(clip: StereoClip) -> StereoClip:
    """The clip as a stereo rig drawn from its seed records it (per-view exposure, noise, blur, JPEG)."""
    rng = np.random.default_rng([clip.seed, 11])
    left_sensor, right_sensor = draw_rig(rng)
    left = np.stack([capture(frame, left_sensor, rng) for frame in clip.left])
    right = np.stack([capture(frame, right_sensor, rng) for frame in clip.right])
    return StereoClip(left, right, clip.disparity, clip.valid, clip.seed, {**clip.meta, "camera": True})


def build_dev_clips(cfg: DevSetConfig, bank: TextureBank | None) -> DevClips:
    """The same clips for the same settings and bank, whoever builds them."""
    if cfg.flying_clips and bank is None:
        raise ValueError("flying dev clips need the texture bank training used (--texture-bank DIR)")
    flying = []
    for seed in DEV_FLYING_SEEDS[: cfg.flying_clips]:
        clip = generate_flying_clip(seed, cfg.height, cfg.width, cfg.frames, bank)
        flying.append(with_camera(clip) if cfg.camera_effects else clip)
    road = [generate_clip(seed, cfg.height, cfg.width, cfg.frames) for seed in DEV_ROAD_SEEDS[: cfg.road_clips]]
    return DevClips(flying, road)


@dataclass
class CheckpointScore:
    name: str
    flying_d1: np.ndarray  # per clip: mean D1 of what is shown over frames 1..N-1, K = the model's largest
    road_d1: np.ndarray
    still_p99: np.ndarray  # per stability clip: p99 |d10 - d9| with frame 0 given 10 times
    seed_p99: np.ndarray  # per stability clip: p99 gap at the last frame after a +-0.01 px seed change

    def to_json(self) -> dict:
        return {"name": self.name, **{key: [float(v) for v in getattr(self, key)]
                                      for key in ("flying_d1", "road_d1", "still_p99", "seed_p99")}}


def _clip_d1(model: RecSM, clip: StereoClip) -> float:
    predictions = run_closed_loop(model, clip)
    return float(np.mean([d1(predictions[i], clip.disparity[i], clip.valid[i]) for i in range(1, len(clip))]))


@torch.no_grad()
def score_checkpoint(name: str, model: RecSM, clips: DevClips, cfg: DevSetConfig, progress=None) -> CheckpointScore:
    """One checkpoint on every dev clip; `progress()` is called once per clip."""
    tick = progress or (lambda: None)

    def each(clip_list):
        values = []
        for clip in clip_list:
            values.append(_clip_d1(model, clip))
            tick()
        return np.array(values, np.float64)

    flying_d1, road_d1 = each(clips.flying), each(clips.road)
    still, seed = [], []
    for clip in clips.flying[: cfg.stability_clips]:
        still.append(static_convergence(model, clip)["change_p99_last"])
        seed.append(perturbation_growth(model, clip)["p99_last"])
        tick()
    return CheckpointScore(name, flying_d1, road_d1, np.array(still), np.array(seed))


@dataclass
class PairedDifference:
    mean: float  # D1 points (percent), this checkpoint minus the reference, averaged over clips
    standard_error: float
    clips: int
    worse_clips: int
    better_clips: int


def paired_difference(values: np.ndarray, reference: np.ndarray) -> PairedDifference | None:
    if len(values) == 0:
        return None
    diff = 100.0 * (values - reference)
    error = float(np.std(diff, ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")
    return PairedDifference(float(diff.mean()), error, len(diff), int((diff > 0).sum()), int((diff < 0).sum()))


@dataclass
class Comparison:
    cfg: DevSetConfig
    scores: list[CheckpointScore]
    flying: list[PairedDifference | None] = field(default_factory=list)  # per score, against scores[0]
    road: list[PairedDifference | None] = field(default_factory=list)


def compare(scores: list[CheckpointScore], cfg: DevSetConfig) -> Comparison:
    """Each checkpoint against the first, clip by clip."""
    reference = scores[0]
    return Comparison(cfg, scores,
                      [paired_difference(s.flying_d1, reference.flying_d1) for s in scores],
                      [paired_difference(s.road_d1, reference.road_d1) for s in scores])
