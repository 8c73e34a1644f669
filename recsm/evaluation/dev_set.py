"""Comparing checkpoints on held-out generated dev clips: the data a training decision is made on.

Real stereo pairs are evaluation data only, so what a run is judged by before it ships is generated:
flying-objects clips seen through a camera rig drawn from each clip's seed (the stand-in for real
imagery) and road clips as `recsm-eval` generates them (the old domain, where a wrong match of a
periodic wall shows). Their seeds are reserved (`data/synthetic.DEV_FLYING_SEEDS`, `DEV_ROAD_SEEDS`):
training never draws them. Held out are the scenes, their motion and the rig; the photographs on the
flying surfaces come from the training texture bank, so a model that has learnt those photographs
and not stereo would not show here (the real Aloe clip of `recsm-eval` is what says so).

Single clips swing by several D1 points between two checkpoints, so a few clips decide nothing. The
comparison runs many short clips and reports each checkpoint's difference to the first *paired* by
clip, with its standard error: a difference within about two standard errors cannot be told from noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from recsm.data.sensor_effects import seen_by_rig
from recsm.data.flying import generate_flying_clip
from recsm.data.synthetic import DEV_FLYING_SEEDS, DEV_ROAD_SEEDS, StereoClip, generate_clip
from recsm.data.texture_bank import TextureBank
from recsm.model.network import RecSM

from .closed_loop import run_closed_loop
from recsm_export.metrics.stereo import d1
from .stability import perturbation_growth, static_convergence


@dataclass(frozen=True)
class DevSetConfig:
    flying_clips: int = 160
    road_clips: int = 48
    frames: int = 10
    height: int = 160
    width: int = 384
    stability_clips: int = 8  # the first flying clips, also measured for a still frame and a perturbed seed
    camera_effects: bool = True  # flying clips seen through a rig drawn from their seed, as in training

    def __post_init__(self) -> None:
        if self.flying_clips < 0 or self.road_clips < 0 or self.flying_clips + self.road_clips == 0:
            raise ValueError(f"the dev set needs at least one clip, got {self.flying_clips} flying and {self.road_clips} road")
        if self.flying_clips > len(DEV_FLYING_SEEDS) or self.road_clips > len(DEV_ROAD_SEEDS):
            raise ValueError(f"at most {len(DEV_FLYING_SEEDS)} flying and {len(DEV_ROAD_SEEDS)} road dev clips are reserved")
        if self.frames < 2:
            raise ValueError(f"a closed loop needs at least 2 frames, got {self.frames}")
        if self.height < 16 or self.width < 16:
            raise ValueError(f"dev clips must be at least 16x16, got {self.height}x{self.width}")
        if not 0 <= self.stability_clips <= self.flying_clips:
            raise ValueError(f"the stability clips are flying clips: at most {self.flying_clips}, got {self.stability_clips}")

    def check_model(self, model: RecSM, name: str) -> None:
        """Before minutes of clips are generated: can this model run them?"""
        multiple = model.cfg.size_multiple
        if self.height % multiple or self.width % multiple:
            raise ValueError(f"{name}: takes frames whose sides are multiples of {multiple}, "
                             f"the dev clips are {self.height}x{self.width}")


def dev_clips(cfg: DevSetConfig, bank: TextureBank | None):
    """Yields ("flying" | "road", clip), one at a time; the same clips for the same settings and bank."""
    if cfg.flying_clips and bank is None:
        raise ValueError("flying dev clips need a texture bank")
    for seed in DEV_FLYING_SEEDS[: cfg.flying_clips]:
        clip = generate_flying_clip(seed, cfg.height, cfg.width, cfg.frames, bank)
        yield "flying", seen_by_rig(clip) if cfg.camera_effects else clip
    for seed in DEV_ROAD_SEEDS[: cfg.road_clips]:
        yield "road", generate_clip(seed, cfg.height, cfg.width, cfg.frames)


@dataclass
class CheckpointScore:
    name: str
    flying_d1: np.ndarray  # per clip: mean D1 of what is shown over frames 1..N-1, K = the model's largest
    road_d1: np.ndarray
    still_p99: np.ndarray  # per stability clip: p99 |d10 - d9| px, frame 0's keyframe output then 10 steps on it
    seed_p99: np.ndarray  # per stability clip: p99 gap px at the last frame after a +-0.01 px seed change

    def to_json(self) -> dict:
        return {"name": self.name, **{key: [float(v) for v in getattr(self, key)]
                                      for key in ("flying_d1", "road_d1", "still_p99", "seed_p99")}}


def clip_d1(model: RecSM, clip: StereoClip) -> float:
    predictions = run_closed_loop(model, clip)
    scores = [d1(predictions[i], clip.disparity[i], clip.valid[i]) for i in range(1, len(clip))]
    if np.isnan(scores).all():
        raise ValueError(f"dev clip {clip.seed} has no pixel with ground truth after frame 0")
    return float(np.nanmean(scores))


@torch.no_grad()
def score_checkpoints(models: dict[str, RecSM], cfg: DevSetConfig, bank: TextureBank | None, progress=None) -> list[CheckpointScore]:
    """Every model on every dev clip; each clip is generated once and dropped once all have run it.
    `progress()` is called once per clip."""
    tick = progress or (lambda: None)
    rows = {name: {"flying": [], "road": [], "still": [], "seed": []} for name in models}
    flying_seen = 0
    for kind, clip in dev_clips(cfg, bank):
        flying_seen += kind == "flying"
        for name, model in models.items():
            rows[name][kind].append(clip_d1(model, clip))
            if kind == "flying" and flying_seen <= cfg.stability_clips:
                rows[name]["still"].append(static_convergence(model, clip)["change_p99_last"])
                rows[name]["seed"].append(perturbation_growth(model, clip)["p99_last"])
        tick()
    return [CheckpointScore(name, *(np.array(row[key], np.float64) for key in ("flying", "road", "still", "seed")))
            for name, row in rows.items()]


@dataclass
class PairedDifference:
    mean: float  # D1 points (percent), this checkpoint minus the reference, averaged over clips
    standard_error: float | None  # None with a single clip
    clips: int
    worse_clips: int
    better_clips: int


def paired_difference(values: np.ndarray, reference: np.ndarray) -> PairedDifference | None:
    """Clip by clip: the spread of the differences, not of the clips, sets the error."""
    values, reference = np.asarray(values, np.float64), np.asarray(reference, np.float64)
    if values.shape != reference.shape:
        raise ValueError(f"paired figures need the same clips, got {values.shape} and {reference.shape}")
    if len(values) == 0:
        return None
    diff = 100.0 * (values - reference)
    error = float(np.std(diff, ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else None
    return PairedDifference(float(diff.mean()), error, len(diff), int((diff > 0).sum()), int((diff < 0).sum()))


@dataclass
class Comparison:
    cfg: DevSetConfig
    scores: list[CheckpointScore]
    flying: list[PairedDifference | None]  # per score, against scores[0]
    road: list[PairedDifference | None]


def compare(scores: list[CheckpointScore], cfg: DevSetConfig) -> Comparison:
    """Each checkpoint against the first, clip by clip."""
    reference = scores[0]
    return Comparison(cfg, scores,
                      [paired_difference(s.flying_d1, reference.flying_d1) for s in scores],
                      [paired_difference(s.road_d1, reference.road_d1) for s in scores])
