"""How low can a calibration of the analytic map's own features bring the worst family's ECE? Fitted on the nine families'
calibration clips pooled and judged on the same clips (in sample: a bound, not a held-out figure). Forms: 0 Platt on the
log score; 1 + the frame's mean log score; 2 + each term's log apart; 3 + each term's frame mean and the frame's spread
of the log score; 4 + the log score times its frame mean.

python experiments/confidence-families-unseen-parts/calibration_bound.py runs/cf-unseen/cache OUT.json
"""

import json
import sys
from pathlib import Path

import numpy as np

from recsm.evaluation.confidence_families import FAMILIES, _subsample, cached_table, fit_logistic, frame_mean, log_score
from recsm.model.analytic_confidence import SCORE_FLOOR
from recsm_export.metrics.sparsification import calibration

SCALES = (19.93, 0.258)  # the shipped map's


def features(table, form: int) -> np.ndarray:
    score = log_score(table, "fixed", SCALES)
    frame = frame_mean(score, table.frame)
    photometric = np.log(SCORE_FLOOR + table.photometric / SCALES[0])
    gradient = np.log(SCORE_FLOOR + table.gradient / SCALES[1])
    columns = [score]
    if form >= 1:
        columns.append(frame)
    if form >= 2:
        columns += [photometric, gradient]
    if form >= 3:
        spread = np.sqrt(np.maximum(frame_mean(score ** 2, table.frame) - frame ** 2, 0))
        columns += [frame_mean(photometric, table.frame), frame_mean(gradient, table.frame), spread]
    if form >= 4:
        columns.append(score * frame)
    return np.stack(columns, 1)[table.has_truth]


def main(cache: str, out: str) -> None:
    folder = next(Path(cache).iterdir())
    tables = {f: cached_table(folder / f"{f}-calibration.npz", None) for f in FAMILIES}
    results = {}
    for form in range(5):
        x = {f: features(t, form) for f, t in tables.items()}
        y = {f: ~t.wrong[t.has_truth] for f, t in tables.items()}
        pooled_x, pooled_y = np.concatenate(list(x.values())), np.concatenate(list(y.values()))
        sub = _subsample(pooled_y.size, 400_000, 53)
        w = fit_logistic(pooled_x[sub], pooled_y[sub])
        ece = {f: calibration(1 / (1 + np.exp(-(x[f] @ w[:-1] + w[-1]))), y[f]).ece for f in FAMILIES}
        results[form] = {"max_ece": max(ece.values()), "ece": ece}
        print(form, round(max(ece.values()), 3), {k: round(v, 3) for k, v in ece.items()}, flush=True)
    Path(out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
