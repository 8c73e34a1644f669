"""recsm-train-confidence: the confidence head (model/confidence.py) trained on a frozen network.

The network's weights are loaded and never change, so the shipped disparity stays byte for byte what it was.
Each generated clip is run once in closed loop, as deployed (the keyframe path on frame 0, then the step
fed its own state, K drawn per clip from `k_cycle`), and what the head reads is cached: its inputs at the
DOM's scale and the target at full resolution, whether the shown disparity is within KITTI's rule. Occluded pixels count: the generators' disparity is
dense, and real ground truth scores them too. Training then only runs the head, so it fits two cores;
the cache makes a rerun of the same command resume where it stopped (clips already cached are read back).
Last, the logit's scale and offset are fitted on further generated clips (Platt scaling, `calibration_clips`) and
folded into the head's last convolution, so its probability means what it says on clips like these.

Generated clips only (flying objects painted with photographs and road scenes, both seen through a drawn
camera rig): real pairs with ground truth are evaluation data. The held-out clips are the dev seeds.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from recsm.data.sensor_effects import seen_by_rig
from recsm.data.flying import generate_flying_clip
from recsm.data.synthetic import DEV_FLYING_SEEDS, DEV_ROAD_SEEDS, StereoClip, generate_clip
from recsm.data.texture_bank import TextureBank, ensure_texture_bank
from recsm.evaluation.closed_loop import to_tensor
from recsm.model.checkpoint import (SHIPPED_CHECKPOINT, load_checkpoint, load_matching_weights, read_checkpoint_metadata,
                                    save_checkpoint)
from recsm.model.confidence import cue_maps
from recsm.model.network import RecSM
from recsm.training.synthetic_source import training_seeds
from recsm_export.files.json_text import json_text
from recsm_export.metrics.sparsification import calibration, d1_ratio, sparsification


@dataclass(frozen=True)
class ConfidenceTrainConfig:
    out: str = field(default="runs/confidence", metadata={"help": "folder for the cache, the report and model.safetensors"})
    checkpoint: str = field(default=str(SHIPPED_CHECKPOINT), metadata={"help": "the frozen network's weights"})
    texture_bank: str = field(default="runs/textures", metadata={"help": "photographs for the flying clips (built there if missing)"})
    clips: int = field(default=160, metadata={"help": "generated training clips"})
    held_out_clips: int = field(default=32, metadata={"help": "dev clips (flying and road, 3:1) for the held-out figures"})
    frames: int = field(default=10, metadata={"help": "frames per clip"})
    height: int = 256
    width: int = 512
    flying_fraction: float = field(default=0.75, metadata={"help": "share of flying-objects clips; the rest are road scenes"})
    k_cycle: tuple[int, ...] = field(default=(3, 3, 1, 3, 2), metadata={"help": "K of clip i is k_cycle[i % len]"})
    channels: int = field(default=8, metadata={"help": "the head's width (RecSMConfig.confidence_channels)"})
    # Every frame runs (the closed loop needs it); frame i of clip j is cached when (i + j) % cache_every == 0: neighbouring
    # frames are much alike, so more clips at the same memory teach more.
    cache_every: int = field(default=1, metadata={"help": "cache every Nth frame of a clip (staggered across clips)"})
    steps: int = field(default=3000, metadata={"help": "training steps; 0 keeps the checkpoint's head (it must have one) and only calibrates it"})
    # Training on a proper scoring rule still leaves the held-out clips' reliability off by a few points (c3: ECE
    # 0.0525); a scale and an offset of the logit fitted on clips neither trained on nor held out correct that.
    calibration_clips: int = field(default=32, metadata={"help": "generated clips, neither training nor held-out, on which the "
                                                                 "logit's scale and offset are fitted (Platt scaling); 0: none"})
    batch_frames: int = 8
    lr: float = 2e-3
    seed: int = 47
    threads: int = 2

    def __post_init__(self) -> None:
        if self.clips < 1 or self.held_out_clips < 1 or self.frames < 2:
            raise ValueError("need at least one training clip, one held-out clip and two frames per clip")
        if not self.k_cycle or min(self.k_cycle) < 1:
            raise ValueError(f"k_cycle must name Ks >= 1, got {self.k_cycle}")
        if not 0 <= self.flying_fraction <= 1:
            raise ValueError(f"flying_fraction must be in [0, 1], got {self.flying_fraction}")
        if self.channels < 1 or self.steps < 0 or self.batch_frames < 1 or self.cache_every < 1 or self.calibration_clips < 0:
            raise ValueError("channels, batch_frames and cache_every must be positive, steps and calibration_clips not negative")


@dataclass
class ClipCache:
    cues: torch.Tensor  # [N, C, h, w] float16
    correct: torch.Tensor  # [N, 1, H, W] bool
    mask: torch.Tensor  # [N, 1, H, W] bool: pixels with a true disparity


def model_with_head(cfg: ConfidenceTrainConfig) -> RecSM:
    """The frozen network from cfg.checkpoint with a fresh head of cfg.channels (or the one it already has)."""
    network = load_checkpoint(cfg.checkpoint)
    # The head's own output, also where the checkpoint ships the analytic map: this trains and judges the head.
    model = RecSM(dataclasses.replace(network.cfg, confidence_channels=cfg.channels, confidence_map="head"))
    model.load_state_dict(network.state_dict(), strict=False)
    if network.confidence_head is not None and network.cfg.confidence_channels == cfg.channels:
        load_matching_weights(model, cfg.checkpoint)
    for name, parameter in model.named_parameters():
        parameter.requires_grad_(name.startswith("confidence_head."))
    return model.eval()


def training_clip(index: int, seed: int, cfg: ConfidenceTrainConfig, bank: TextureBank, kind: str | None = None) -> StereoClip:
    flying = kind == "flying" if kind else index % 4 < round(4 * cfg.flying_fraction)
    if flying:
        clip = generate_flying_clip(seed, cfg.height, cfg.width, cfg.frames, bank)
    else:
        clip = generate_clip(seed, cfg.height, cfg.width, cfg.frames, bank=bank if index % 2 else None)
    return seen_by_rig(clip)


@torch.no_grad()
def cache_clip(model: RecSM, clip: StereoClip, k: int, path: Path, keep=lambda index: True) -> None:
    """Closed loop over the clip; what the head reads of each frame `keep` selects, written whole to `path` (.npz)."""
    cues, correct, mask, state = [], [], [], None
    for index, (left, right) in enumerate(zip(clip.left, clip.right)):
        result = model.step(to_tensor(left), to_tensor(right), state, k=None if state is None else k)
        state = result.state
        if not keep(index):
            continue
        cues.append(cue_maps(result.confidence_inputs)[0].half().numpy())
        gt = clip.disparity[index]
        shown = result.shown[0, 0].numpy()
        correct.append((d1_ratio(shown, gt) <= 1.0)[None])  # KITTI's rule, as recsm-eval and recsm-run --gt score it
        mask.append((np.isfinite(gt) & (gt > 0))[None])
    arrays = {"cues": np.stack(cues), "correct": np.stack(correct), "mask": np.stack(mask)}
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_cache(paths: list[Path]) -> ClipCache:
    parts = {"cues": [], "correct": [], "mask": []}
    for path in paths:
        with np.load(path) as data:
            for name in parts:
                parts[name].append(torch.from_numpy(data[name]))
    return ClipCache(torch.cat(parts["cues"]), torch.cat(parts["correct"]), torch.cat(parts["mask"]))


def frame_batches(cache: ClipCache, size: int = 8):
    """The cached frames' indices, `size` at a time (the whole cache at full resolution would not fit in memory)."""
    frames = cache.cues.shape[0]
    for start in range(0, frames, size):
        yield torch.arange(start, min(start + size, frames))


def head_probability(model: RecSM, cache: ClipCache, index: torch.Tensor) -> torch.Tensor:
    head = model.confidence_head
    return head.full_resolution(head.coarse_logit(cache.cues[index].float()))


def held_out_figures(model: RecSM, cache: ClipCache) -> dict:
    """ECE (10 bins), AUSE and D1 at 85 % over the held-out frames, pooled."""
    probabilities = []
    with torch.no_grad():
        for index in frame_batches(cache):
            probabilities.append(head_probability(model, cache, index))
    conf = torch.cat(probabilities).numpy()
    mask, correct = cache.mask.numpy(), cache.correct.numpy()
    cal = calibration(conf[mask], correct[mask])
    # The curve needs errors, not outcomes: a wrong pixel as ratio 2, a correct one 0 (the D1 rule's threshold is 1).
    pseudo_gt = np.full(mask.sum(), 100.0)
    curve = sparsification(conf[mask], np.where(correct[mask], 100.0, 200.0), pseudo_gt)
    return {"ece": cal.ece, "ause": curve.ause, "d1": float(1 - correct[mask].mean()), "d1_at_85": curve.d1_at(0.85),
            "oracle_at_85": curve.oracle_at(0.85), "calibration": cal.to_dict(), "sparsification": curve.to_dict()}


def _cache_clips(model: RecSM, cfg: ConfidenceTrainConfig, bank: TextureBank, seeds: list[int], kinds: list[str | None],
                 folder: Path, log, every: int = 1) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for index, (seed, kind) in enumerate(zip(seeds, kinds)):
        k = cfg.k_cycle[index % len(cfg.k_cycle)]
        kept = "" if every == 1 else f"_every{every}"
        path = folder / f"{kind or 'train'}_{seed}_k{k}_{cfg.height}x{cfg.width}x{cfg.frames}{kept}.npz"
        if not path.exists():
            started = time.time()
            cache_clip(model, training_clip(index, seed, cfg, bank, kind), k, path,
                       keep=lambda frame, index=index: (frame + index) % every == 0)
            log(f"cached {path.name} ({index + 1}/{len(seeds)}, {time.time() - started:.1f} s)")
        paths.append(path)
    return paths


def train_head(model: RecSM, train_cache: ClipCache, held_cache: ClipCache, cfg: ConfidenceTrainConfig, log) -> list[float]:
    """AdamW on the head alone, cross-entropy against KITTI's rule on the cached frames; the held-out figures every 250 steps."""
    parameters = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(parameters, lr=cfg.lr, weight_decay=1e-4)
    warm = max(1, cfg.steps // 20)  # a short warm-up, then a cosine decay to zero
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimiser, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(1.0, s / cfg.steps))))
    generator = torch.Generator().manual_seed(cfg.seed)
    frames, started, history = train_cache.cues.shape[0], time.time(), []
    model.confidence_head.train()
    for step in range(1, cfg.steps + 1):
        index = torch.randint(frames, (cfg.batch_frames,), generator=generator)
        probability = head_probability(model, train_cache, index).clamp(1e-6, 1 - 1e-6)
        mask = train_cache.mask[index]
        loss = F.binary_cross_entropy(probability[mask], train_cache.correct[index][mask].float())
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        history.append(float(loss.detach()))
        if step % 250 == 0 or step == cfg.steps:
            model.confidence_head.eval()
            figures = held_out_figures(model, held_cache)
            model.confidence_head.train()
            log(f"step {step}: loss {np.mean(history[-250:]):.4f}, held-out ECE {figures['ece']:.4f}, AUSE {figures['ause']:.4f}, "
                f"D1 at 85 % {100 * figures['d1_at_85']:.2f} % (all {100 * figures['d1']:.2f} %), {time.time() - started:.0f} s")
    model.confidence_head.eval()
    return history


def fit_logit_scaling(model: RecSM, cache: ClipCache, max_pixels: int = 4_000_000, seed: int = 0) -> dict:
    """Platt scaling: the scale and offset of the head's logit that minimise the cross-entropy on `cache`'s pixels
    with a true disparity (a random subset of at most max_pixels), by L-BFGS on the two numbers."""
    head, logits, outcomes = model.confidence_head, [], []
    with torch.no_grad():
        for index in frame_batches(cache):
            logit = head.full_resolution_logit(head.coarse_logit(cache.cues[index].float()))
            mask = cache.mask[index]
            logits.append(logit[mask])
            outcomes.append(cache.correct[index][mask].float())
    logit, outcome = torch.cat(logits), torch.cat(outcomes)
    if logit.numel() > max_pixels:
        chosen = torch.randperm(logit.numel(), generator=torch.Generator().manual_seed(seed))[:max_pixels]
        logit, outcome = logit[chosen], outcome[chosen]
    scale, offset = torch.ones((), requires_grad=True), torch.zeros((), requires_grad=True)
    optimiser = torch.optim.LBFGS([scale, offset], lr=0.5, max_iter=100, line_search_fn="strong_wolfe")

    def closure():
        optimiser.zero_grad()
        loss = F.binary_cross_entropy_with_logits(scale * logit + offset, outcome)
        loss.backward()
        return loss

    optimiser.step(closure)
    with torch.no_grad():
        before = float(F.binary_cross_entropy_with_logits(logit, outcome))
        after = float(F.binary_cross_entropy_with_logits(scale * logit + offset, outcome))
    return {"scale": float(scale.detach()), "offset": float(offset.detach()), "pixels": int(logit.numel()), "loss_before": before, "loss_after": after}


def train_confidence(cfg: ConfidenceTrainConfig, log=print) -> dict:
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    model = model_with_head(cfg)
    carried = read_checkpoint_metadata(cfg.checkpoint)  # the network's provenance travels with its weights
    if cfg.steps == 0 and json.loads(carried.get("recsm_config", "{}")).get("confidence_channels") != cfg.channels:
        raise ValueError(f"--steps 0 calibrates the checkpoint's own head, and {cfg.checkpoint} has none of {cfg.channels} channels")
    bank = TextureBank.load(ensure_texture_bank(cfg.texture_bank, log))
    flying = math.ceil(cfg.held_out_clips * 3 / 4)
    held_seeds = list(DEV_FLYING_SEEDS[:flying]) + list(DEV_ROAD_SEEDS[: cfg.held_out_clips - flying])
    held_kinds = ["flying"] * flying + ["road"] * (cfg.held_out_clips - flying)
    held_cache = load_cache(_cache_clips(model, cfg, bank, held_seeds, held_kinds, out / "held-out", log))
    # Training and calibration seeds come from one sequence, so they never overlap (nor meet a held-out seed).
    seeds = training_seeds(cfg.clips + cfg.calibration_clips, cfg.seed)
    started, history = time.time(), []
    if cfg.steps:
        train_cache = load_cache(_cache_clips(model, cfg, bank, seeds[: cfg.clips], [None] * cfg.clips, out / "cache", log, cfg.cache_every))
        log(f"cache: {train_cache.cues.shape[0]} training frames, {held_cache.cues.shape[0]} held-out frames")
        history = train_head(model, train_cache, held_cache, cfg, log)
        del train_cache
    figures = held_out_figures(model, held_cache)
    scaling = None
    if cfg.calibration_clips:
        calibration_cache = load_cache(_cache_clips(model, cfg, bank, seeds[cfg.clips:], [None] * cfg.calibration_clips,
                                                    out / "calibration", log, cfg.cache_every))
        scaling = fit_logit_scaling(model, calibration_cache, seed=cfg.seed)
        model.confidence_head.fold_logit_scaling(scaling["scale"], scaling["offset"])
        scaling["held_out_before"] = {"ece": figures["ece"], "ause": figures["ause"], "d1_at_85": figures["d1_at_85"]}
        figures = held_out_figures(model, held_cache)
        log(f"calibrated on {calibration_cache.cues.shape[0]} frames: logit x {scaling['scale']:.3f} {scaling['offset']:+.3f}; held-out ECE "
            f"{scaling['held_out_before']['ece']:.4f} -> {figures['ece']:.4f}, AUSE {scaling['held_out_before']['ause']:.4f} -> {figures['ause']:.4f}")
    target = out / "model.safetensors"
    metadata = {key: value for key, value in carried.items() if key not in ("format", "recsm_config")}
    if cfg.steps:
        metadata["confidence_train_config"] = json.dumps(dataclasses.asdict(cfg))
        metadata["confidence_head"] = "trained by recsm-train-confidence on the frozen network (every other tensor is the checkpoint's, bit for bit)"
    metadata["confidence_held_out"] = json.dumps({"clips": cfg.held_out_clips, **{k: figures[k] for k in ("ece", "ause", "d1", "d1_at_85")}})
    if scaling:
        metadata["confidence_logit_scaling"] = json.dumps({**scaling, "clips": cfg.calibration_clips, "seed": cfg.seed})
    save_checkpoint(model, target, metadata)
    report = {"config": dataclasses.asdict(cfg), "held_out": figures, "logit_scaling": scaling, "losses": history[-1:],
              "seconds": time.time() - started, "checkpoint": str(target)}
    tmp = out / ".report.json.tmp"
    tmp.write_text(json_text(report, indent=1))
    os.replace(tmp, out / "report.json")
    return report
