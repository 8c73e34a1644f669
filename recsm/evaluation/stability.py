"""Is the recursion contractive? Two measurements a deployed stream depends on.

- Perturbation growth: the closed loop run twice, from the keyframe's state and from it plus
  uniform noise of +-amplitude px, compared on what each shows. A contractive step lets the difference die out; an amplifying
  one turns the last bit of a seed (another runtime, another thread count) into pixels of
  disagreement after a few frames.
- Static scene: one frame fed again and again (a parked car, a robot standing still). The output
  should settle (|d_n - d_(n-1)| -> 0) and not get worse than after the first step; otherwise
  sensor noise on a live stream shows as flicker.
- Noisy still scene: one frame seen again and again through a camera's sensor noise (fresh Gaussian noise
  per view and frame, rounded to 8 bits), as a camera on a parked robot delivers it. How far the shown
  output moves from frame to frame, beside StereoSGBM on the same frames: a recursive video model should
  move less than a memoryless per-frame matcher.
"""

from __future__ import annotations

import numpy as np
import torch

from recsm.data.synthetic import StereoClip
from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width
from recsm.model.network import RecSM

from recsm_export.metrics import stereo as metrics
from .closed_loop import to_tensor


@torch.no_grad()
def perturbation_growth(model: RecSM, clip: StereoClip, k: int | None = None, amplitude: float = 0.01, seed: int = 0) -> dict:
    """p99 and max of |run(seed) - run(seed + noise)| per frame over the clip, on the shown outputs (frame 0:
    the two seeds themselves)."""
    model.eval()
    rng = np.random.default_rng(seed)
    left0, right0 = to_tensor(clip.left[0]), to_tensor(clip.right[0])
    start = model.keyframe(left0, right0)
    noise = torch.from_numpy(rng.uniform(-amplitude, amplitude, start.shape).astype(np.float32))
    a, b = start, start + noise
    shown_a, shown_b = a, b
    p99, worst = [], []
    for index in range(len(clip)):
        if index:
            left, right = to_tensor(clip.left[index]), to_tensor(clip.right[index])
            step_a, step_b = model.step(left, right, a, k=k), model.step(left, right, b, k=k)
            (a, shown_a), (b, shown_b) = (step_a.state, step_a.shown), (step_b.state, step_b.shown)
        gap = (shown_a - shown_b).abs().flatten().numpy()
        p99.append(float(np.percentile(gap, 99)))
        worst.append(float(gap.max()))
    return {"amplitude": amplitude, "frames": len(clip), "p99_per_frame": p99, "max_per_frame": worst,
            "p99_last": p99[-1], "max_last": worst[-1]}


@torch.no_grad()
def static_convergence(model: RecSM, clip: StereoClip, frame: int = 0, k: int | None = None, steps: int = 10) -> dict:
    """The keyframe output of one frame, then `steps` steps on that same frame; changes and D1 of what is shown."""
    model.eval()
    left, right = to_tensor(clip.left[frame]), to_tensor(clip.right[frame])
    gt, valid = clip.disparity[frame], clip.valid[frame]
    current = model.step(left, right, None)
    change_p99, d1 = [], []
    for _ in range(steps):
        following = model.step(left, right, current.state, k=k)
        change_p99.append(float(np.percentile((following.shown - current.shown).abs().flatten().numpy(), 99)))
        d1.append(metrics.d1(following.shown[0, 0].numpy(), gt, valid))
        current = following
    return {"frame": frame, "steps": steps, "change_p99_per_step": change_p99, "d1_per_step": d1,
            "change_p99_last": change_p99[-1], "d1_first": d1[0], "d1_last": d1[-1]}


def noisy_still_frames(image: np.ndarray, frames: int, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """[frames, H, W, 3] uint8: `image` with fresh Gaussian noise of `sigma` gray levels in each frame, rounded and clipped."""
    noise = rng.normal(0.0, sigma, (frames, *image.shape))
    return np.clip(np.rint(image[None].astype(np.float64) + noise), 0, 255).astype(np.uint8)


@torch.no_grad()
def noisy_still_flicker(model: RecSM, clip: StereoClip, frame: int = 0, k: int | None = None, sigma: float = 2.0,
                        frames: int = 20, first_measured: int = 10, seed: int = 0) -> dict:
    """One frame of `clip` seen `frames` times with fresh sensor noise (noisy_still_frames, left and right drawn
    apart): the keyframe path on the first, the step on the rest. Flicker at frame n is the p99 of |d_n - d_(n-1)|
    over frames first_measured..frames-1 (the recursion has settled by then): RecSM's shown output on every pixel,
    StereoSGBM's on the pixels it keeps in both frames (its holes are not motion)."""
    if not 1 <= first_measured < frames:
        raise ValueError(f"first_measured must lie in 1..frames-1={frames - 1}, got {first_measured}")
    model.eval()
    rng = np.random.default_rng(seed)
    lefts = noisy_still_frames(clip.left[frame], frames, sigma, rng)
    rights = noisy_still_frames(clip.right[frame], frames, sigma, rng)
    matcher = sgbm_for_width(lefts.shape[2])  # as the real clip's report runs it
    recsm_flicker, sgbm_flicker, confident_flicker = [], [], []
    state, shown, previous_sgbm, confidence = None, None, None, None
    for index, (left, right) in enumerate(zip(lefts, rights)):
        result = model.step(to_tensor(left), to_tensor(right), state, k=None if state is None else k)
        previous_shown, state, shown = shown, result.state, result.shown[0, 0].numpy()
        previous_confidence = confidence
        confidence = None if result.confidence is None else result.confidence[0, 0].numpy()
        if index < first_measured - 1:
            continue  # the recursion still settling: StereoSGBM's first frame compared is the one before first_measured
        sgbm = sgbm_disparity(matcher, left, right)
        if index >= first_measured:
            change = np.abs(shown - previous_shown)
            recsm_flicker.append(float(np.percentile(change, 99)))
            kept = (sgbm > 0) & (previous_sgbm > 0)
            sgbm_flicker.append(float(np.percentile(np.abs(sgbm - previous_sgbm)[kept], 99)) if kept.any() else float("nan"))
            if confidence is not None and kept.any():
                # Ours at SGBM's density: the pixels most confident in both frames, as many as SGBM keeps in both.
                both = np.minimum(confidence, previous_confidence).ravel()
                chosen = np.argsort(-both, kind="stable")[: int(kept.sum())]
                confident_flicker.append(float(np.percentile(change.ravel()[chosen], 99)))
        previous_sgbm = sgbm
    report = {"frame": frame, "sigma": sigma, "frames": frames, "first_measured": first_measured, "seed": seed,
              "recsm_p99_per_frame": recsm_flicker, "sgbm_p99_per_frame": sgbm_flicker,
              "recsm_p99_mean": float(np.mean(recsm_flicker)), "sgbm_p99_mean": float(np.nanmean(sgbm_flicker))}
    if confident_flicker:
        report["recsm_confident_p99_mean"] = float(np.mean(confident_flicker))  # on the pixels kept at SGBM's density
    return report
