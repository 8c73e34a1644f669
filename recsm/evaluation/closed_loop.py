"""Closed-loop evaluation of a torch RecSM on stereo clips, as deployed: the keyframe path on
frame 0, then the step model fed its own previous state; what is scored is what a user sees."""

from __future__ import annotations

import numpy as np
import torch

from recsm.data.synthetic import StereoClip
from recsm.model.network import RecSM

from recsm_export.metrics import stereo as metrics


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """HxWx3 uint8 RGB -> [1,3,H,W] float32 0..255."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).unsqueeze(0).float()


@torch.no_grad()
def run_closed_loop(model: RecSM, clip: StereoClip, k: int | None = None, seed: np.ndarray | None = None) -> np.ndarray:
    """-> [N,H,W] float32 predictions as shown: the keyframe path on frame 0, then each step from the previous state.

    With `seed` (HxW px), frame 0's output is the seed itself (a run started from a given disparity)."""
    return _closed_loop(model, clip, k, seed)[0]


@torch.no_grad()
def run_closed_loop_with_confidence(model: RecSM, clip: StereoClip, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(predictions, confidences) [N,H,W] of run_closed_loop; the model must output a confidence."""
    if not model.has_confidence:
        raise ValueError("this checkpoint outputs no confidence (recsm-train-confidence trains a head; confidence_map='analytic' needs none)")
    predictions, confidences = _closed_loop(model, clip, k, None)
    return predictions, np.stack(confidences)


@torch.no_grad()
def run_closed_loop_left_right(model: RecSM, clip: StereoClip, weights, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(predictions, confidences) [N,H,W] of the left-right mode (recsm_export/runtime/left_right.py): the clip's
    closed loop, and beside it a second one on the mirrored, swapped views whose right-view disparity checks it."""
    from recsm_export.runtime.left_right import left_right_confidence, left_right_difference

    predictions, confidences = _closed_loop(model, clip, k, None)
    mirrored = StereoClip(clip.right[:, :, ::-1], clip.left[:, :, ::-1], clip.disparity, clip.valid, clip.seed, clip.meta)
    right_views = _closed_loop(model, mirrored, k, None)[0][:, :, ::-1]
    return predictions, np.stack([left_right_confidence(c, left_right_difference(p, np.ascontiguousarray(r)), weights)
                                  for p, c, r in zip(predictions, confidences, right_views)])


def _closed_loop(model: RecSM, clip: StereoClip, k: int | None, seed: np.ndarray | None):
    model.eval()
    predictions, confidences, state = [], [], None
    for left, right in zip(clip.left, clip.right):
        l, r = to_tensor(left), to_tensor(right)
        if state is None and seed is not None:
            state = shown = torch.from_numpy(np.asarray(seed, np.float32))[None, None]
            confidences.append(None)
        else:
            result = model.step(l, r, state, k=None if state is None else k)
            state, shown = result.state, result.shown
            confidences.append(None if result.confidence is None else result.confidence[0, 0].numpy())
        predictions.append(shown[0, 0].numpy())
    return np.stack(predictions), confidences


def filled_ground_truth(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Ground truth with each hole filled by its nearest known pixel: a seed a step can start from."""
    import cv2

    known = valid.astype(bool)
    if known.all() or not known.any():
        return np.where(known, disparity, 0).astype(np.float32)
    # Labels of the nearest zero of the input: the known pixels are the zeros here.
    _, labels = cv2.distanceTransformWithLabels((~known).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    values = np.zeros(labels.max() + 1, np.float32)
    values[labels[known]] = disparity[known]
    return np.where(known, disparity, values[labels]).astype(np.float32)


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


def real_clip_report(model: RecSM, clip: StereoClip, ks: list[int]) -> dict:
    """A real clip scored by its protocol (means over *all* frames, frame 0 included; holes are errors):
    RecSM closed loop for each k, a run seeded with the (inpainted) ground truth of frame 0 at the
    largest k, and StereoSGBM with the protocol's settings. Also returns the predictions for pictures."""
    from .baselines import sgbm_disparity, sgbm_for_width

    runs = {f"recsm_k{k}": run_closed_loop(model, clip, k=k) for k in ks}
    runs[f"recsm_k{ks[-1]}_gt_seeded"] = run_closed_loop(model, clip, k=ks[-1], seed=filled_ground_truth(clip.disparity[0], clip.valid[0]))
    matcher = sgbm_for_width(clip.left.shape[2])
    runs["sgbm"] = np.stack([sgbm_disparity(matcher, l, r) for l, r in zip(clip.left, clip.right)])
    summary = {}
    for name, predictions in runs.items():
        scored = sequence_metrics(predictions, clip)
        d1 = [f["d1"] for f in scored["frames"]]
        row = dict(scored["mean"])
        row["d1_first10"], row["d1_last10"] = float(np.mean(d1[:10])), float(np.mean(d1[-10:]))
        row["drift_d1_last10_over_first10"] = row["d1_last10"] / max(row["d1_first10"], 1e-9)
        row["d1_per_frame"] = d1
        summary[name] = row
    return {"summary": summary, "predictions": runs}


def _summary(per_clip: list[dict], first_frame: int) -> dict:
    """Means over frames >= first_frame of every clip, and the drift ratio (last 10 vs first 10 D1)."""
    rows = [f for clip in per_clip for f in clip["frames"][first_frame:]]
    keys = sorted({k for row in rows for k in row})
    mean = {k: float(np.nanmean([row[k] for row in rows if k in row])) for k in keys}
    drifts = []
    for clip in per_clip:
        d1 = [f["d1"] for f in clip["frames"]]
        if len(d1) >= 20:
            drifts.append(float(np.mean(d1[-10:]) / max(np.mean(d1[:10]), 1e-9)))
    mean["drift_d1_last10_over_first10_max"] = max(drifts) if drifts else float("nan")
    return mean


def evaluate_clips(model: RecSM, clips: list[StereoClip], ks: list[int]) -> dict:
    """Closed-loop RecSM for each k, StereoSGBM and copy-previous on the same frames.

    copy_previous_gt copies the previous frame's *ground truth*: an oracle of how much the scene
    changes between frames, stricter than copying any estimate.

    Means are over frames 1..N-1 (where a previous frame exists, so every method is judged on the
    same frames); frame 0 (the keyframe) is reported separately.
    """
    from .baselines import sgbm_disparity, sgbm_matcher

    methods: dict[str, list[dict]] = {f"recsm_k{k}": [] for k in ks}
    methods["sgbm"], methods["copy_previous_gt"] = [], []
    keyframe, first_clip_predictions = [], {}
    for clip in clips:
        for k in ks:
            predictions = run_closed_loop(model, clip, k=k)
            methods[f"recsm_k{k}"].append(sequence_metrics(predictions, clip))
        keyframe.append(methods[f"recsm_k{ks[-1]}"][-1]["frames"][0])
        matcher = sgbm_matcher(float(clip.disparity.max()))
        sgbm = np.stack([sgbm_disparity(matcher, l, r) for l, r in zip(clip.left, clip.right)])
        if not first_clip_predictions:  # kept for the picture of the first clip
            first_clip_predictions = {f"recsm_k{ks[-1]}": predictions, "sgbm": sgbm}
        methods["sgbm"].append(sequence_metrics(sgbm, clip))
        copy = np.concatenate([clip.disparity[:1] * 0, clip.disparity[:-1]])  # frame 0 has no previous
        methods["copy_previous_gt"].append(sequence_metrics(copy, clip))
    return {
        "clips": [{"seed": c.seed, "frames": len(c), "height": c.left.shape[1], "width": c.left.shape[2]} for c in clips],
        "summary": {name: _summary(per_clip, first_frame=1) for name, per_clip in methods.items()},
        "keyframe_frame0": {k: float(np.nanmean([f[k] for f in keyframe])) for k in keyframe[0]},
        "per_clip": {name: [{"seed": c.seed, **r} for c, r in zip(clips, per_clip)] for name, per_clip in methods.items()},
        "first_clip_predictions": first_clip_predictions,  # arrays, not for JSON: recsm-eval pops them
    }
