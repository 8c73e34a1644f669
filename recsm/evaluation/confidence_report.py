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

import cv2
import numpy as np

from recsm.data.synthetic import StereoClip
from recsm_export.files.staging import write_file_atomically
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
            "ece": reliability.ece, "sparsification": curve.to_dict(), "calibration": reliability.to_dict()}


def confidence_figure(name: str, report: dict, path: str | os.PathLike) -> Path:
    """Two panels: the sparsification curves (ours, the oracle, SGBM's point) and the reliability diagram."""
    height, width, margin = 360, 460, 56
    canvas = np.full((height + 2 * margin, 2 * width + 3 * margin, 3), 255, np.uint8)
    curve, reliability = report["sparsification"], report["calibration"]
    d1_top = max(0.05, 1.15 * max(curve["d1"] + [report["sgbm"]["d1"] if np.isfinite(report["sgbm"]["d1"]) else 0]))

    def panel(x0: int, title: str, x_label: str, y_label: str, y_max: float, x_ticks, y_ticks, y_format):
        cv2.rectangle(canvas, (x0, margin), (x0 + width, margin + height), (0, 0, 0), 1)
        cv2.putText(canvas, title, (x0, margin - 24), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (0, 0, 0), 1, cv2.LINE_AA)
        for value in x_ticks:
            x = x0 + int(value * width)
            cv2.line(canvas, (x, margin + height), (x, margin + height + 5), (0, 0, 0), 1)
            cv2.putText(canvas, f"{value:.1f}", (x - 10, margin + height + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
        for value in y_ticks:
            y = margin + height - int(value / y_max * height)
            cv2.line(canvas, (x0 - 5, y), (x0, y), (0, 0, 0), 1)
            cv2.putText(canvas, y_format(value), (x0 - 44, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(canvas, x_label, (x0 + width // 2 - 80, margin + height + 38), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(canvas, y_label, (x0, margin - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (60, 60, 60), 1, cv2.LINE_AA)

        def point(x: float, y: float) -> tuple[int, int]:
            return x0 + int(round(x * width)), margin + height - int(round(min(y, y_max) / y_max * height))
        return point

    left = margin
    to_px = panel(left, f"{name}: D1 of the pixels kept (AUSE {report['ause']:.4f})", "fraction of pixels kept", "D1 %", d1_top,
                  np.arange(0.0, 1.01, 0.2), np.linspace(0, d1_top, 5)[1:], lambda v: f"{100 * v:.0f}")
    for values, colour in ((curve["oracle"], (150, 150, 150)), (curve["d1"], (200, 80, 0))):
        points = np.array([to_px(f, v) for f, v in zip(curve["fractions"], values)], np.int32)
        cv2.polylines(canvas, [points], False, colour, 2, cv2.LINE_AA)
    if np.isfinite(report["sgbm"]["d1"]):
        cv2.drawMarker(canvas, to_px(report["sgbm"]["density"], report["sgbm"]["d1"]), (0, 0, 200), cv2.MARKER_CROSS, 14, 2)
    legend = [("ours", (200, 80, 0)), ("oracle", (150, 150, 150)), ("StereoSGBM", (0, 0, 200))]
    for i, (label, colour) in enumerate(legend):
        y = margin + 16 + 16 * i
        cv2.line(canvas, (left + 10, y - 4), (left + 30, y - 4), colour, 2)
        cv2.putText(canvas, label, (left + 36, y), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)

    right = 2 * margin + width
    to_px = panel(right, f"reliability (ECE {report['ece']:.3f}, 10 bins)", "predicted confidence", "observed share correct",
                  1.0, np.arange(0.0, 1.01, 0.2), np.arange(0.2, 1.01, 0.2), lambda v: f"{v:.1f}")
    cv2.line(canvas, to_px(0, 0), to_px(1, 1), (170, 170, 170), 1, cv2.LINE_AA)
    edges, observed, counts = reliability["edges"], reliability["observed"], reliability["counts"]
    for b, count in enumerate(counts):
        if count and observed[b] >= 0:
            x_a, y = to_px(edges[b], observed[b])
            x_b, bottom = to_px(edges[b + 1], 0)
            cv2.rectangle(canvas, (x_a + 2, y), (x_b - 2, bottom), (200, 80, 0), -1)
    path = Path(path)
    ok, data = cv2.imencode(".png", canvas)
    if not ok:
        raise OSError(f"{path}: could not encode the PNG")
    write_file_atomically(path, data.tobytes())
    return path
