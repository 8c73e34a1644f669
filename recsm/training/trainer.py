"""The training loop behind `recsm-train`.

Each step draws sequences of `sequence_length` frames and unrolls them as deployed: the keyframe
path on the first frame, then the step model, whose context is either the previous frame's ground
truth degraded like an estimate or the model's own (detached) previous output. The keyframe path
is trained on every first frame.

Checkpoints: `model.safetensors` (weights + config, what load_checkpoint reads) and
`train_state.safetensors` (weights, Adam state, step, RNG state) for --resume; both written
atomically, so a killed run leaves the previous complete pair. At every validation the weights are
also kept as `model_stepN.safetensors`, so the best validated step can be chosen after the run.

With `average_from`, a running mean of the weights (parameters and batch-norm statistics) taken every
`average_every` steps from that step on is written beside them as `model_average.safetensors`
(and `model_average_stepN.safetensors` at validations). Checkpoints of one fine-tune differ by about a
dev point from one validation to the next (run 24); a mean of many (stochastic weight averaging) is the
usual answer to such step-to-step noise.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from torch.optim.swa_utils import AveragedModel

from ..checkpoint import CheckpointError, first_config_difference, in_module, load_matching_weights, save_checkpoint, save_safetensors_atomically
from ..config import RecSMConfig
from ..data.synthetic import VALIDATION_SEEDS, generate_clip
from ..evaluation import run_closed_loop, sequence_metrics
from ..loss import recsm_loss
from ..model import RecSM
from .context import degrade_disparity
from .schedule import PaperSchedule

STATE_FORMAT = "recsm-train-state/1"


@dataclass
class TrainConfig:
    preset: str = "lite"
    # Overrides the preset's RecSMConfig.upsample_guidance (the joint-bilateral term of the convex upsampler); None keeps it.
    upsample_guidance: float | None = None
    # Overrides the preset's RecSMConfig.upsample_photometric (the photometric term at the output); None keeps it.
    upsample_photometric: float | None = None
    # Overrides the preset's RecSMConfig.keyframe_steps (inference only: here, the validation's keyframes); None keeps it.
    keyframe_steps: int | None = None
    k: int = 3
    data: str = "synthetic"  # "synthetic" or "kitti"
    data_root: str | None = None
    steps: int = 20_000
    batch_size: int = 4
    crop: tuple[int, int] = (192, 384)
    out: str = "runs/lite"
    resume: bool = False
    init_from: str | None = None  # start from these weights (fine-tuning) with a fresh optimizer and schedule
    reinitialise: tuple[str, ...] = ()  # modules (e.g. "mrems.1") that start fresh instead of from init_from
    train_only: tuple[str, ...] = ()  # modules to optimise; the rest stays as init_from left it (BN statistics too)
    seed: int = 0
    sequence_length: int = 3
    own_output_probability: float = 0.5  # context of the 2nd frame: own output vs degraded ground truth
    pool_clips: int = 160
    clip_size: tuple[int, int] = (256, 512)
    clip_frames: int = 10
    eval_every: int = 500
    checkpoint_every: int = 250
    eval_frames: int = 10
    threads: int = 0  # 0: torch's default
    # Real image statistics: share of the pool from the flying-objects generator, its photographs,
    # per-view camera realism, and still sequences.
    flying_fraction: float = 0.0
    texture_bank: str | None = None  # folder; built from the installed packages' photographs when it has no bank.json
    camera_effects: bool = False
    static_probability: float = 0.0
    road_photo_fraction: float = 0.0  # share of road clips with photographs on half their surfaces
    # Still sequences: weight of |step(c) - c| where c is the model's own previous output, so a repeated
    # frame settles on a fixed point instead of flickering.
    settle_weight: float = 0.0
    # Contraction: weight of |step(c + noise) - step(c)| on the last frame of each sequence, and the noise (px).
    consistency_weight: float = 0.0
    consistency_noise: float = 0.5
    # Own-output contexts of the second frame: the first frame's output first runs through a uniform 0..N more steps
    # on the first frame (no gradient), so the step learns to correct the states a long stream reaches, not only
    # states one step old (on still sequences: the iterates a parked camera produces).
    context_iterations: int = 0
    # Weight of occluded pixels (left view only, the left border's band included) relative to valid ones.
    occluded_weight: float = 0.0
    peak_lr: float = PaperSchedule.peak_lr  # the schedule's plateau; lower keeps a fine-tune near the weights it starts from
    # Weight average: from this step on (None: off), the weights after every `average_every`-th step enter a running mean.
    average_from: int | None = None
    average_every: int = 25


@dataclass
class TrainResult:
    steps_done: int
    final_loss: float
    seconds: float
    checkpoint: Path
    history: list[dict] = field(default_factory=list)
    average_checkpoint: Path | None = None  # the weight average's file, when one was kept


def build_source(cfg: TrainConfig):
    if cfg.data == "synthetic":
        from .synthetic_source import DataMix, SyntheticSource

        cache = Path(cfg.out) / "clip_cache"
        mix = DataMix(cfg.flying_fraction, cfg.texture_bank, cfg.camera_effects, cfg.static_probability, cfg.road_photo_fraction)
        return SyntheticSource(cfg.pool_clips, *cfg.clip_size, cfg.clip_frames, cache, base_seed=cfg.seed, mix=mix)
    if cfg.data == "kitti":
        from ..data.kitti import KittiSource

        if not cfg.data_root:
            raise ValueError("--data kitti needs --data-root PATH")
        return KittiSource(cfg.data_root)
    raise ValueError(f"unknown data source {cfg.data!r}; use 'synthetic' or 'kitti'")


def context_noise(context: torch.Tensor, amplitude: float) -> torch.Tensor:
    """Uniform per-pixel noise of +-amplitude plus a smooth field of the same size: what a slightly
    different runtime, seed or sensor frame does to the previous disparity."""
    b, _, h, w = context.shape
    pixel = (torch.rand_like(context) * 2 - 1) * amplitude
    coarse = torch.rand(b, 1, max(h // 16, 1), max(w // 16, 1), dtype=context.dtype) * 2 - 1
    smooth = torch.nn.functional.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False) * amplitude
    return context + pixel + smooth


def iterate_context(model: RecSM, left: torch.Tensor, right: torch.Tensor, context: torch.Tensor, k: int, steps: int) -> torch.Tensor:
    """`steps` more steps of the recursion on one frame, without gradient: the state a stream reaches.
    In training mode, as the trainer's other own-output contexts are made (batch statistics)."""
    with torch.no_grad():
        for _ in range(steps):
            context = model.step(left, right, context, k=k).state
    return context


def sequence_loss(model: RecSM, batch, k: int, rng: np.random.Generator, own_output_probability: float,
                  consistency_weight: float = 0.0, consistency_noise: float = 0.5, settle_weight: float = 0.0,
                  occluded_weight: float = 0.0, context_iterations: int = 0) -> torch.Tensor:
    """Unroll one batch of sequences and sum the per-frame losses (averaged over frames).

    With consistency_weight > 0 the last step also runs from its context plus noise, and the
    distance between the two outputs is penalised: the step learns to be contractive, so tiny
    differences in the previous disparity die out over a stream instead of growing. With
    settle_weight > 0, on still sequences a step from the model's own output is pulled towards
    that output: a scene that does not change should give a disparity that does not change. With
    context_iterations N > 0 the second frame's own-output context is first iterated a uniform 0..N more
    steps on the first frame, without gradient."""
    cfg = model.cfg
    total, previous = 0.0, None
    frames = batch.left.shape[0]
    for t in range(frames):
        left, right, gt, valid = batch.left[t], batch.right[t], batch.disparity[t], batch.valid[t]
        if t == 0 and batch.context is None:
            previous, out = model.keyframe(left, right)
        else:
            own_context = False
            if t == 0:
                context = batch.context
            elif t == 1 and rng.random() >= own_output_probability:
                context = degrade_disparity(batch.disparity[0])
            else:
                context, own_context = previous.detach(), True
                if t == 1 and context_iterations > 0:
                    context = iterate_context(model, batch.left[0], batch.right[0], context, k, int(rng.integers(0, context_iterations + 1)))
            previous, out = model(left, right, context, k=k)
            if settle_weight > 0 and own_context and batch.still is not None and bool(batch.still.any()):
                settle = torch.nn.functional.smooth_l1_loss(previous[batch.still], context[batch.still], beta=0.1)
                total = total + settle_weight * settle
            if consistency_weight > 0 and t == frames - 1:
                perturbed, _ = model(left, right, context_noise(context, consistency_noise), k=k)
                gap = torch.nn.functional.smooth_l1_loss(perturbed, previous.detach(), beta=0.1)
                total = total + frames * consistency_weight * gap
        total = total + recsm_loss(cfg, out, gt, valid, occluded_weight=occluded_weight)
    return total / frames


def freeze_all_but(model: RecSM, modules: tuple[str, ...]) -> list[torch.nn.Parameter]:
    """Only the parameters under `modules` keep requires_grad; returns them. Raises for a name that matches none."""
    names = dict(model.named_parameters())
    for module in modules:
        if not any(in_module(n, module) for n in names):
            raise ValueError(f"--train-only {module!r}: the model has no parameters under that name")
    trainable = []
    for name, parameter in names.items():
        parameter.requires_grad_(any(in_module(name, m) for m in modules))
        if parameter.requires_grad:
            trainable.append(parameter)
    return trainable


def training_mode(model: RecSM) -> None:
    """model.train(), except that batch norms with frozen parameters keep their running statistics:
    a frozen module then computes exactly what it computed before fine-tuning."""
    model.train()
    for module in model.modules():
        if isinstance(module, torch.nn.modules.batchnorm._BatchNorm) and not any(p.requires_grad for p in module.parameters()):
            module.eval()


def validate(model: RecSM, clips, k: int) -> dict:
    results = [sequence_metrics(run_closed_loop(model, clip, k=k), clip)["mean"] for clip in clips]
    training_mode(model)
    return {key: float(np.mean([r[key] for r in results])) for key in results[0]}


def save_train_state(path: Path, model: RecSM, optimizer: torch.optim.Optimizer, step: int, rng: np.random.Generator, train_cfg: TrainConfig,
                     history: list, average: AveragedModel | None = None) -> None:
    tensors = {f"model/{n}": t.detach().contiguous() for n, t in model.state_dict().items()}
    if average is not None:
        tensors.update({f"average/{n}": t.detach().clone().contiguous() for n, t in average.state_dict().items()})
    names = {id(p): n for n, p in model.named_parameters()}
    for group in optimizer.param_groups:
        for p in group["params"]:
            for key, value in optimizer.state.get(p, {}).items():
                tensors[f"adam/{names[id(p)]}/{key}"] = torch.as_tensor(value).detach().clone().contiguous()
    tensors["rng/torch"] = torch.get_rng_state()
    metadata = {
        "format": STATE_FORMAT,
        "step": str(step),
        "recsm_config": model.cfg.to_json(),
        "train_config": json.dumps(asdict(train_cfg)),
        "numpy_rng": json.dumps(rng.bit_generator.state),
        "history": json.dumps(history[-200:]),
    }
    save_safetensors_atomically(tensors, metadata, path)


def load_train_state(path: Path, model: RecSM, optimizer: torch.optim.Optimizer, rng: np.random.Generator,
                     average: AveragedModel | None = None) -> tuple[int, list]:
    """Restores model, optimizer and RNG (and the weight average, when the state has one and `average` is given)."""
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            if metadata.get("format") != STATE_FORMAT:
                raise CheckpointError(f"{path}: not a RecSM training state")
            stored = RecSMConfig.from_json(metadata["recsm_config"])
            if stored != model.cfg:
                field_name, want, have = first_config_difference(model.cfg, stored)
                option = {"upsample_guidance": "--upsample-guidance", "upsample_photometric": "--upsample-photometric",
                          "keyframe_steps": "--keyframe-steps"}.get(field_name)
                hint = f" (the state was trained with it at 0: resume with {option} 0)" if option and have == 0 else ""
                raise CheckpointError(f"{path}: training state was made for a different model config: {field_name!r} is {have!r} "
                                      f"there, {want!r} here{hint}")
            tensors = {key: f.get_tensor(key) for key in f.keys()}
    except CheckpointError:
        raise
    except Exception as error:  # safetensors raises several types for damaged files
        raise CheckpointError(f"{path}: cannot read training state ({error})") from error
    model.load_state_dict({k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")})
    params = dict(model.named_parameters())
    for key, value in tensors.items():
        if key.startswith("adam/"):
            name, state_key = key[len("adam/"):].rsplit("/", 1)
            optimizer.state[params[name]][state_key] = value
    if average is not None and any(key.startswith("average/") for key in tensors):
        average.load_state_dict({k[len("average/"):]: v for k, v in tensors.items() if k.startswith("average/")})
    torch.set_rng_state(tensors["rng/torch"])
    rng.bit_generator.state = json.loads(metadata["numpy_rng"])
    return int(metadata["step"]), json.loads(metadata.get("history", "[]"))


def train(cfg: TrainConfig, progress=None, log=print, stop_after: int | None = None) -> TrainResult:
    """Run (or resume) training; returns where the final weights are.

    stop_after ends the run early at that step (after its checkpoint), as if it had been killed.
    """
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    overrides = {name: value for name, value in (("upsample_guidance", cfg.upsample_guidance),
                                                 ("upsample_photometric", cfg.upsample_photometric),
                                                 ("keyframe_steps", cfg.keyframe_steps)) if value is not None}
    model_cfg = RecSMConfig.preset(cfg.preset, num_scs=cfg.k, **overrides)
    model = RecSM(model_cfg)
    if not cfg.peak_lr > 0:
        raise ValueError(f"--peak-lr must be positive, got {cfg.peak_lr}")
    if cfg.context_iterations < 0:
        raise ValueError(f"--context-iterations must be 0 or more, got {cfg.context_iterations}")
    if not cfg.occluded_weight >= 0:
        raise ValueError(f"--occluded-weight must be 0 or more, got {cfg.occluded_weight}")
    if cfg.average_from is not None and not 0 <= cfg.average_from < cfg.steps:
        raise ValueError(f"--average-from must lie in 0..{cfg.steps - 1} (the run's steps), got {cfg.average_from}")
    if cfg.average_every < 1:
        raise ValueError(f"--average-every must be 1 or more, got {cfg.average_every}")
    if cfg.data == "synthetic" and (cfg.crop[0] > cfg.clip_size[0] or cfg.crop[1] > cfg.clip_size[1]):
        # Said before the pool is generated, not minutes later at the first batch.
        raise ValueError(f"--crop {cfg.crop[0]} {cfg.crop[1]} is larger than the generated clips (--clip-size {cfg.clip_size[0]} {cfg.clip_size[1]})")
    if cfg.init_from and cfg.resume:
        raise ValueError("--init-from starts a new run; it cannot be combined with --resume")
    if cfg.reinitialise and not cfg.init_from:
        raise ValueError("--reinitialise names modules that do not load from --init-from: it needs --init-from")
    if cfg.train_only and not (cfg.init_from or cfg.resume):
        raise ValueError("--train-only keeps the other modules as a checkpoint left them: it needs --init-from (or --resume)")
    if cfg.init_from:
        fresh = load_matching_weights(model, cfg.init_from, tuple(cfg.reinitialise))
        grown = [name for name in fresh if not any(in_module(name, m) for m in cfg.reinitialise)]
        message = f"initialised from {cfg.init_from}"
        if cfg.reinitialise:
            message += f"; reinitialised: {', '.join(cfg.reinitialise)}"
        if grown:
            message += f"; newly initialised: {', '.join(grown)}"
        log(message)
    parameters = freeze_all_but(model, tuple(cfg.train_only)) if cfg.train_only else list(model.parameters())
    training_mode(model)
    schedule = PaperSchedule(cfg.steps, start_lr=min(PaperSchedule.start_lr, cfg.peak_lr), peak_lr=cfg.peak_lr)
    optimizer = torch.optim.Adam(parameters, lr=schedule.start_lr, betas=(0.9, 0.999))
    state_path = out / "train_state.safetensors"
    step, history = 0, []
    # A copy of the model whose weights and batch-norm statistics are the running mean (torch's SWA helper).
    average = AveragedModel(model, use_buffers=True) if cfg.average_from is not None else None
    if cfg.resume:
        if not state_path.exists():
            raise FileNotFoundError(f"--resume: no training state at {state_path}")
        step, history = load_train_state(state_path, model, optimizer, rng, average)
        log(f"resumed at step {step}")
    average_path = out / "model_average.safetensors"
    if cfg.flying_fraction > 0 or cfg.road_photo_fraction > 0:
        from ..data.texture_bank import ensure_texture_bank

        ensure_texture_bank(cfg.texture_bank, log)
    source = build_source(cfg)
    validation_clips = [generate_clip(s, *cfg.clip_size, cfg.eval_frames) for s in VALIDATION_SEEDS[:2]]
    flying_validation = []
    if cfg.flying_fraction > 0:
        from ..data.flying import generate_flying_clip
        from ..data.texture_bank import TextureBank

        bank = TextureBank.load(cfg.texture_bank)
        flying_validation = [generate_flying_clip(s, *cfg.clip_size, cfg.eval_frames, bank) for s in VALIDATION_SEEDS[:2]]
    log_path = out / "train_log.jsonl"
    started, recent = time.time(), []
    loss_value = float("nan")
    while step < cfg.steps:
        for group in optimizer.param_groups:
            group["lr"] = schedule.lr(step)
        batch = source.sample(rng, cfg.batch_size, cfg.crop, cfg.sequence_length)
        loss = sequence_loss(model, batch, cfg.k, rng, cfg.own_output_probability, cfg.consistency_weight, cfg.consistency_noise,
                             cfg.settle_weight, cfg.occluded_weight, cfg.context_iterations)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"loss is {loss.item()} at step {step}; lower the learning rate or check the data")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(parameters, 1.0)
        optimizer.step()
        step += 1
        if average is not None and step >= cfg.average_from and (step - cfg.average_from) % cfg.average_every == 0:
            average.update_parameters(model)
        loss_value = float(loss.item())
        recent.append(loss_value)
        record = {"step": step, "loss": loss_value, "lr": schedule.lr(step - 1), "elapsed_s": round(time.time() - started, 1)}
        if step % cfg.eval_every == 0 or step == cfg.steps:
            record["validation"] = validate(model, validation_clips, cfg.k)
            log(f"step {step}: validation {record['validation']}")
            if flying_validation:
                record["validation_flying"] = validate(model, flying_validation, cfg.k)
                log(f"step {step}: validation (flying) {record['validation_flying']}")
            # The weights behind each validation figure stay: the best one can be picked afterwards.
            save_checkpoint(model, out / f"model_step{step}.safetensors", checkpoint_metadata(step, cfg))
            if has_average(average):
                record["validation_average"] = validate(average.module, validation_clips, cfg.k)
                if flying_validation:
                    record["validation_average_flying"] = validate(average.module, flying_validation, cfg.k)
                log(f"step {step}: validation of the weight average ({int(average.n_averaged)} steps) {record['validation_average']}")
                save_average(average, out / f"model_average_step{step}.safetensors", step, cfg)
        with open(log_path, "a") as f:
            f.write(json.dumps(record) + "\n")
        history.append({"step": step, "loss": float(np.mean(recent[-50:]))})
        if progress is not None:
            progress(step, cfg.steps, float(np.mean(recent[-20:])))
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            save_train_state(state_path, model, optimizer, step, rng, cfg, history, average)
            save_checkpoint(model, out / "model.safetensors", checkpoint_metadata(step, cfg))
            if has_average(average):
                save_average(average, average_path, step, cfg)
        if stop_after is not None and step >= stop_after:
            break
    return TrainResult(step, loss_value, time.time() - started, out / "model.safetensors", history,
                       average_path if has_average(average) else None)


def checkpoint_metadata(step: int, cfg: TrainConfig) -> dict[str, str]:
    """What every checkpoint of a run records beside its weights: the step and the run's settings."""
    return {"train_step": str(step), "train_config": json.dumps(asdict(cfg))}


def has_average(average: AveragedModel | None) -> bool:
    """True once the weight average has taken a step of this run (before that its weights are no mean)."""
    return average is not None and int(average.n_averaged) > 0


def save_average(average: AveragedModel, path: Path, step: int, cfg: TrainConfig) -> None:
    """The weight average as an ordinary checkpoint (what load_checkpoint reads), naming the steps it holds."""
    save_checkpoint(average.module, path, {**checkpoint_metadata(step, cfg), "averaged_steps": str(int(average.n_averaged))})
