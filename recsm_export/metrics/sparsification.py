"""How a confidence map is judged (numpy only): sparsification curves, AUSE, error at a density, calibration.

Rank the pixels by confidence, drop the least confident, and plot the D1 of what is kept against the fraction
kept: the sparsification curve. The oracle ranks by the true error instead; the area between the two curves
(AUSE, kept fractions 0.10..1.00, trapezoid) is 0 for a perfect ranking. A classical matcher leaves holes, so
it has one point: its density and its D1; ours is compared at that density. Calibration: the expected
calibration error of the predicted probability of a correct pixel against the observed rate, in 10 equal bins.

A pixel is wrong by KITTI's D1 rule: |error| > 3 px and > 5 % of the true disparity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KEPT_FRACTIONS = np.round(np.arange(0.10, 1.0001, 0.05), 2)


def d1_ratio(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """|error| / max(3, 0.05 * gt): a pixel is wrong by D1 exactly where this exceeds 1 (inf where pred is not finite)."""
    ratio = np.abs(np.asarray(pred, np.float64) - gt) / np.maximum(3.0, 0.05 * np.asarray(gt, np.float64))
    return np.where(np.isfinite(ratio), ratio, np.inf)


@dataclass
class Sparsification:
    fractions: np.ndarray  # kept fractions, ascending
    d1: np.ndarray  # D1 (0..1) of the most confident pixels at each fraction
    oracle: np.ndarray  # the same with pixels ranked by their true error
    pixels: int

    @property
    def ause(self) -> float:
        """The area between this curve and the oracle's: 0 for a perfect ranking."""
        return float(np.trapezoid(self.d1 - self.oracle, self.fractions))

    @property
    def area(self) -> float:
        """The area under the curve itself (AUSC): lower is better, the oracle's is the floor."""
        return float(np.trapezoid(self.d1, self.fractions))

    def d1_at(self, fraction: float) -> float:
        return float(np.interp(fraction, self.fractions, self.d1))

    def oracle_at(self, fraction: float) -> float:
        return float(np.interp(fraction, self.fractions, self.oracle))

    def to_dict(self) -> dict:
        return {"fractions": self.fractions.tolist(), "d1": self.d1.tolist(), "oracle": self.oracle.tolist(),
                "ause": self.ause, "area": self.area, "pixels": self.pixels}


def _kept_error_rate(wrong_sorted: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """wrong_sorted: bool, most trusted first -> D1 of the first round(f * n) pixels for each f."""
    n = wrong_sorted.size
    cumulative = np.concatenate([[0], np.cumsum(wrong_sorted)])
    counts = np.maximum(1, np.round(fractions * n).astype(np.int64))
    return cumulative[counts] / counts


def sparsification(confidence: np.ndarray, pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
                   fractions: np.ndarray = KEPT_FRACTIONS) -> Sparsification:
    """Pooled over every pixel given (arrays of any matching shape; valid defaults to gt > 0)."""
    gt = np.asarray(gt, np.float64)
    mask = np.isfinite(gt) & (gt > 0) if valid is None else np.asarray(valid, bool) & np.isfinite(gt)
    if not mask.any():
        raise ValueError("sparsification needs at least one pixel with ground truth")
    ratio = d1_ratio(np.asarray(pred)[mask], gt[mask])
    wrong = ratio > 1.0
    conf = np.nan_to_num(np.asarray(confidence, np.float64)[mask], nan=-1.0)
    by_confidence = wrong[np.argsort(-conf, kind="stable")]
    by_error = wrong[np.argsort(ratio, kind="stable")]
    return Sparsification(np.asarray(fractions, np.float64), _kept_error_rate(by_confidence, fractions),
                          _kept_error_rate(by_error, fractions), int(mask.sum()))


@dataclass
class Calibration:
    edges: np.ndarray  # 11 bin edges in 0..1
    predicted: np.ndarray  # mean confidence per bin (NaN where empty)
    observed: np.ndarray  # share of correct pixels per bin
    counts: np.ndarray

    @property
    def ece(self) -> float:
        filled = self.counts > 0
        return float(np.sum(self.counts[filled] * np.abs(self.predicted[filled] - self.observed[filled])) / self.counts.sum())

    def to_dict(self) -> dict:
        return {"edges": self.edges.tolist(), "predicted": np.nan_to_num(self.predicted, nan=-1).tolist(),
                "observed": np.nan_to_num(self.observed, nan=-1).tolist(), "counts": self.counts.tolist(), "ece": self.ece}


def calibration(confidence: np.ndarray, correct: np.ndarray, bins: int = 10) -> Calibration:
    """Reliability of probabilities `confidence` (0..1) for the boolean outcomes `correct`, pooled."""
    conf = np.clip(np.asarray(confidence, np.float64).ravel(), 0.0, 1.0)
    correct = np.asarray(correct, bool).ravel()
    if conf.size == 0:
        raise ValueError("calibration needs at least one pixel")
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.minimum((conf * bins).astype(np.int64), bins - 1)
    counts = np.bincount(index, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        predicted = np.bincount(index, conf, bins) / counts
        observed = np.bincount(index, correct.astype(np.float64), bins) / counts
    return Calibration(edges, predicted, observed, counts)
