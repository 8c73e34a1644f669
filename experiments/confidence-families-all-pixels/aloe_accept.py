"""confidence-families-all-pixels (docs/experiments.md): the real clip accepts or refuses what the rule chose.

The rule chose head+analytic: the logistic over the head's logit and the analytic map's terms
(confidence_families.learned_features), here fitted on all six families' dev tables at once (what leave-one-out
fitted on five), with the study's scales. Beside it, as the floor it must meet, the analytic map with the constants
the same study fitted (the map that ships if the choice is refused). Aloe closed loop at K=3 in torch, frames 1-29,
recsm-eval's confidence report.

    python experiments/confidence-families-all-pixels/aloe_accept.py STUDY_DIR ALOE_DIR OUT.json
"""
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from recsm.data.aloe import aloe_clip
from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width
from recsm.evaluation.closed_loop import to_tensor
from recsm.evaluation.confidence_families import FAMILIES, PixelTable, _subsample, fit_logistic, learned_features
from recsm.evaluation.confidence_report import confidence_clip_report
from recsm.model.analytic_confidence import AnalyticConfidenceConfig, analytic_confidence, analytic_terms
from recsm.model.checkpoint import load_checkpoint
from recsm.model.network import RecSM

study, aloe, out = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
report = json.loads((study / "report.json").read_text())
cfg = report["config"]
scales = (report["scales"]["photometric"], report["scales"]["gradient"])
cache = next((study / "cache").glob("*_every-pixel"))
tables = []
for family in FAMILIES:
    with np.load(cache / f"{family}-dev.npz") as data:
        table = PixelTable(*(data[f.name] for f in dataclasses.fields(PixelTable)))
    tables.append(table.where(table.scored(cfg["pixels"])))
pooled = PixelTable.concatenate(tables)
fit = _subsample(pooled.wrong.size, cfg["max_fit_pixels"], cfg["seed"])
weights = fit_logistic(learned_features(pooled, scales)[fit], ~pooled.wrong[fit])

torch.set_num_threads(2)
network = load_checkpoint(cfg["checkpoint"])
model = RecSM(dataclasses.replace(network.cfg, confidence_map="head"))
model.load_state_dict(network.state_dict())
model.eval()
refit = AnalyticConfidenceConfig(**{**report["analytic"]["chosen"], "left_right": None})
clip = aloe_clip(aloe)
predictions, combined, analytic, head = [], [], [], []
state = None
with torch.no_grad():
    for left, right in zip(clip.left, clip.right):
        l, r = to_tensor(left), to_tensor(right)
        result = model.step(l, r, state, k=None if state is None else cfg["k"])
        state = result.state
        shown = result.shown
        p = result.confidence[0, 0].double().clamp(1e-7, 1 - 1e-7).numpy()
        e, g = (t[0, 0].numpy().ravel() for t in analytic_terms(l, r, shown, cfg["window"]))
        zeros = np.zeros_like(e)
        frame = PixelTable(zeros.astype(bool), np.log(p / (1 - p)).astype(np.float32).ravel(), e, g, zeros, zeros, zeros,
                           zeros.astype(np.int8), zeros.astype(bool), zeros.astype(bool), zeros.astype(np.int32))
        logit = (learned_features(frame, scales) @ weights[:-1] + weights[-1]).reshape(p.shape)
        predictions.append(shown[0, 0].numpy())
        combined.append(1 / (1 + np.exp(-logit)))
        analytic.append(analytic_confidence(l, r, shown, refit)[0, 0].numpy())
        head.append(p)
matcher = sgbm_for_width(clip.left.shape[2])
sgbm = np.stack([sgbm_disparity(matcher, a, b) for a, b in zip(clip.left, clip.right)])
predictions = np.stack(predictions)
keys = ("d1_all", "sgbm", "d1_at_sgbm_density", "d1_at_85", "ause", "ece", "d1_top_10", "d1_top_25")
result = {"weights": weights.tolist(), "analytic_refit": dataclasses.asdict(refit)}
for name, confidences in (("head+analytic", combined), ("analytic-refit", analytic), ("head", head)):
    row = confidence_clip_report(predictions, np.stack(confidences).astype(np.float32), clip, sgbm)
    result[name] = {k: row[k] for k in keys}
    print(name, {k: row[k] for k in keys if k != "sgbm"}, file=sys.stderr)
out.write_text(json.dumps(result, indent=1))
