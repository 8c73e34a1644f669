"""Stereo metrics in numpy (no torch): EPE, KITTI D1, bad-N, density, temporal EPE.

Every metric takes (pred, gt, valid=None). Without a mask, pixels where gt is finite and > 0 are
valid (KITTI's convention: 0 means no ground truth). Predictions that are not finite count as
errors of infinite size. An empty valid set gives NaN, never a division by zero.
"""

from __future__ import annotations

import numpy as np


def valid_mask(gt: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    gt = np.asarray(gt)
    mask = np.isfinite(gt) & (gt > 0)
    if valid is not None:
        valid = np.asarray(valid)
        if valid.shape != gt.shape:
            raise ValueError(f"valid mask shape {valid.shape} differs from ground truth shape {gt.shape}")
        mask &= valid.astype(bool)
    return mask


def _errors(pred, gt, valid):
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction shape {pred.shape} differs from ground truth shape {gt.shape}")
    mask = valid_mask(gt, valid)
    err = np.abs(pred[mask] - gt[mask])
    err[~np.isfinite(err)] = np.inf
    return err, gt[mask]


def _mean_or_nan(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else float("nan")


def epe(pred, gt, valid=None) -> float:
    """Mean absolute disparity error over valid pixels (px)."""
    err, _ = _errors(pred, gt, valid)
    return _mean_or_nan(err)


def d1(pred, gt, valid=None) -> float:
    """KITTI D1: fraction of valid pixels with error > 3 px AND > 5 % of the true disparity."""
    err, truth = _errors(pred, gt, valid)
    return _mean_or_nan(((err > 3.0) & (err > 0.05 * truth)).astype(np.float64))


def bad(pred, gt, valid=None, threshold: float = 3.0) -> float:
    """Fraction of valid pixels with error > threshold px."""
    err, _ = _errors(pred, gt, valid)
    return _mean_or_nan((err > threshold).astype(np.float64))


def bad1(pred, gt, valid=None) -> float:
    return bad(pred, gt, valid, 1.0)


def bad2(pred, gt, valid=None) -> float:
    return bad(pred, gt, valid, 2.0)


def bad3(pred, gt, valid=None) -> float:
    return bad(pred, gt, valid, 3.0)


def density(pred, gt=None, valid=None) -> float:
    """Fraction of pixels with a prediction (finite and > 0); over valid gt pixels when gt is given."""
    pred = np.asarray(pred)
    has = np.isfinite(pred) & (pred > 0)
    if gt is None:
        return _mean_or_nan(has.ravel().astype(np.float64))
    return _mean_or_nan(has[valid_mask(gt, valid)].astype(np.float64))


def tepe(pred_prev, pred, gt_prev, gt, valid_prev=None, valid=None) -> float:
    """Temporal EPE: mean |(pred - pred_prev) - (gt - gt_prev)| over pixels valid in both frames."""
    both = valid_mask(gt_prev, valid_prev) & valid_mask(gt, valid)
    change_pred = np.asarray(pred, np.float64) - np.asarray(pred_prev, np.float64)
    change_gt = np.asarray(gt, np.float64) - np.asarray(gt_prev, np.float64)
    err = np.abs(change_pred[both] - change_gt[both])
    err[~np.isfinite(err)] = np.inf
    return _mean_or_nan(err)


def frame_metrics(pred, gt, valid=None) -> dict[str, float]:
    """All single-frame metrics at once."""
    return {
        "epe": epe(pred, gt, valid),
        "d1": d1(pred, gt, valid),
        "bad1": bad1(pred, gt, valid),
        "bad2": bad2(pred, gt, valid),
        "bad3": bad3(pred, gt, valid),
        "density": density(pred, gt, valid),
    }
