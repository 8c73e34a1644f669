"""How well the confidence tells a user which pixels to trust, as recsm-eval reports it.

Per clip, closed loop as deployed, pixels with ground truth of frames first..N-1 pooled: the sparsification
curve of our confidence (D1 of the most confident pixels against the fraction kept), the oracle's (pixels
ranked by their true error) and StereoSGBM's single point (the share of those pixels it keeps, and its D1 on
them); D1 at SGBM's density and at 85 %, AUSE, and the reliability of the probability (ECE, 10 bins).
The metrics are recsm_export.metrics.sparsification's, the ones recsm-run's --gt uses.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from recsm.data.synthetic import StereoClip
from recsm_export.metrics.sparsification import calibration, d1_ratio, sparsification

DENSITY = 0.85  # the second operating point the report gives (the first is SGBM's own density)


def confidence_clip_report(predictions: np.ndarray, confidences: np.ndarray, clip: StereoClip, sgbm: np.ndarray,
                           first_frame: int = 1) -> dict:
    """predictions/confidences/sgbm [N, H, W] of one clip; pixels with ground truth (clip.valid) of frames first_frame.."""
    frames = slice(first_frame, None)
    gt, valid = clip.disparity[frames], clip.valid[frames] & (clip.disparity[frames] > 0)
    curve = sparsification(confidences[frames], predictions[frames], gt, valid)
    sgbm_kept = valid & (sgbm[frames] > 0)
    sgbm_density = float(sgbm_kept.sum() / valid.sum())
    sgbm_d1 = float(np.mean(d1_ratio(sgbm[frames][sgbm_kept], gt[sgbm_kept]) > 1.0)) if sgbm_kept.any() else float("nan")
    correct = d1_ratio(predictions[frames][valid], gt[valid]) <= 1.0
    reliability = calibration(confidences[frames][valid], correct)
    return {"frames": [first_frame, len(clip) - 1], "pixels": curve.pixels, "d1_all": float(1 - correct.mean()),
            "sgbm": {"density": sgbm_density, "d1": sgbm_d1},
            "d1_at_sgbm_density": curve.d1_at(sgbm_density), "oracle_at_sgbm_density": curve.oracle_at(sgbm_density),
            "d1_at_85": curve.d1_at(DENSITY), "oracle_at_85": curve.oracle_at(DENSITY), "ause": curve.ause,
            "d1_top_10": curve.d1_at(0.10), "d1_top_25": curve.d1_at(0.25),
            "ece": reliability.ece, "sparsification": curve.to_dict(), "calibration": reliability.to_dict()}


def confidence_figure(name: str, report: dict, path: str | os.PathLike) -> Path:
    """Two panels: the sparsification curves (ours, the oracle, SGBM's point) and the reliability diagram."""
    from .charts import confidence_chart

    return confidence_chart(name, report, path)
