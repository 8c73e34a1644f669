"""Scoring a run against ground truth (--gt): each frame's file paired by name, the metrics of
recsm_export.metrics (EPE, D1, bad-3, TEPE; with a confidence the sparsification's AUSE, and D1 on the kept
pixels), kept resumable."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recsm_export.files.disparity_io import read_kitti_png
from recsm_export.metrics import stereo as metrics
from recsm_export.metrics.sparsification import sparsification

from .output_folder import ResumeFileError
from .source import StereoSource


def ground_truth_files(gt_dir: Path, source: StereoSource) -> dict[str, Path]:
    """Ground truth by frame name (file stem), never by position: an extra or missing file must not
    shift every frame's truth. A folder none of whose names is a frame's is an error."""
    files = {p.stem: p for p in sorted(Path(gt_dir).iterdir()) if p.suffix.lower() == ".png"}
    if not files:
        raise FileNotFoundError(f"{gt_dir}: no KITTI disparity PNGs for --gt")
    names = source.known_names()
    expected = names if names is not None else [source.frame_name(i) for i in range(len(files) + 1)]
    if not set(files) & set(expected):
        raise ValueError(f"{gt_dir}: no ground-truth file is named after a frame (frames are named like "
                         f"{expected[0]!r}, ground truth like {next(iter(files))!r}): --gt pairs them by file name")
    return files


class GroundTruthScorer:
    """Scores each frame against its ground truth (paired by file name) and the frame before it (TEPE)."""

    def __init__(self, gt_files: dict[str, Path]):
        self.gt_files = gt_files
        self.rows: list[dict] = []
        self.previous = None  # (disparity, (gt, valid)) of the frame before, when it had ground truth

    def to_state(self) -> dict[str, np.ndarray]:
        """The rows so far and the disparity TEPE needs next, for the resume file: a resumed run's metrics are
        an uninterrupted run's."""
        previous = np.zeros((0, 0), np.float32) if self.previous is None else self.previous[0]
        return {"scorer_rows": np.array(json.dumps(self.rows, default=float)), "scorer_previous": previous}

    def load_state(self, state: dict) -> None:
        try:
            self.rows = json.loads(str(state["scorer_rows"]))
            previous = np.asarray(state["scorer_previous"], np.float32)
            if not isinstance(self.rows, list) or (previous.size and not self.rows):
                raise ValueError("rows and the previous disparity disagree")
            self.previous = None
            if previous.size and self.rows[-1].get("gt", True) is not None:
                self.previous = (previous, read_kitti_png(self.gt_files[self.rows[-1]["name"]]))
        except (KeyError, ValueError, TypeError, AttributeError) as error:
            raise ResumeFileError(f"--resume: the metrics so far are missing or damaged ({error}); rerun with --overwrite") from error

    def score(self, index: int, name: str, disparity: np.ndarray, confidence: np.ndarray | None = None,
              kept: np.ndarray | None = None) -> None:
        """disparity: every pixel, as the runner gave it. With a confidence, the frame's sparsification (AUSE) too, and
        with `kept` (the pixels above --min-confidence) D1 and density on those beside D1 on all."""
        if name not in self.gt_files:
            self.rows.append({"frame": index, "name": name, "gt": None})
            self.previous = None
            return
        gt, valid = read_kitti_png(self.gt_files[name])
        if gt.shape != disparity.shape:
            raise ValueError(f"{self.gt_files[name]}: ground truth is {gt.shape}, frames are {disparity.shape}")
        row = {"frame": index, "name": name, **metrics.frame_metrics(disparity, gt, valid)}
        if self.previous is not None:
            prev_disp, (prev_gt, prev_valid) = self.previous
            row["tepe"] = metrics.tepe(prev_disp, disparity, prev_gt, gt, prev_valid, valid)
        if confidence is not None and valid.any():
            curve = sparsification(confidence, disparity, gt, valid)
            row["ause"], row["sparsification_area"] = curve.ause, curve.area
        if kept is not None and valid.any():
            row["density_kept"] = float(kept[valid].mean())
            row["d1_kept"] = metrics.d1(disparity, gt, valid & kept) if (valid & kept).any() else float("nan")
        self.rows.append(row)
        self.previous = (disparity, (gt, valid))

    def summary(self) -> dict:
        scored = [r for r in self.rows if r.get("gt", True) is not None]
        keys = ("epe", "d1", "bad3", "tepe", "ause", "sparsification_area", "d1_kept", "density_kept")
        def mean_of(key):
            values = [r[key] for r in scored if key in r and r[key] is not None and np.isfinite(r[key])]
            return float(np.mean(values)) if values else float("nan")
        mean = {k: mean_of(k) for k in keys if k in ("epe", "d1", "bad3", "tepe") or any(k in r for r in scored)}
        return {"frames_scored": len(scored), "gt_files": len(self.gt_files), "mean": mean, "per_frame": scored}
