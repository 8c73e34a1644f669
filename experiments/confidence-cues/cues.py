"""Texture and distinctiveness beside the analytic map's two terms (docs/experiments.md, confidence-cues; with --grey the
photometric errors of the grey level, confidence-cues-grey).

python experiments/confidence-cues/cues.py CACHE_DIR OUT.json [--grey COLOUR_OUT.json]

With --grey the first column is the grey level's error, so the shipped map (the colour views' error) is read from the
colour run's figures: the same clips and network outputs.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from recsm.data.texture_bank import TextureBank
from recsm.evaluation.closed_loop import to_tensor
from recsm.evaluation.confidence_families import (FAMILIES, FamilyStudyConfig, _ause, _subsample, dev_seeds, family_clip,
                                                  fit_logistic)
from recsm.model.analytic_confidence import SCORE_FLOOR, box_filter, disparity_gradient, photometric_error
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint
from recsm.training.synthetic_source import training_seeds
from recsm_export.metrics.sparsification import calibration, d1_ratio

CANDIDATES = {"two-term": [0, 1], "texture": [0, 1, 2], "distinctiveness": [0, 1, 3], "texture+distinctiveness": [0, 1, 2, 3]}
GREY_CANDIDATES = ("texture", "texture+distinctiveness")


def cue_columns(l, r, d, window, scales, grey=False):
    """[the map's two logged terms, log(1 + sigma), log distinctiveness], each [1, 1, H, W]."""
    if grey:
        l, r = l.mean(dim=1, keepdim=True), r.mean(dim=1, keepdim=True)
    e = box_filter(photometric_error(l, r, d), window)
    g = box_filter(disparity_gradient(d), window)
    e_minus = box_filter(photometric_error(l, r, d - 1.0), window)
    e_plus = box_filter(photometric_error(l, r, d + 1.0), window)
    grey_left = l.mean(dim=1, keepdim=True)
    sigma = (box_filter(grey_left * grey_left, window) - box_filter(grey_left, window) ** 2).clamp_min(0).sqrt()
    e_term = SCORE_FLOOR + e / scales[0]
    return [torch.log(e_term), torch.log(SCORE_FLOOR + g / scales[1]), torch.log1p(sigma),
            torch.log(e_term / (SCORE_FLOOR + torch.minimum(e_minus, e_plus) / scales[0]))]


@torch.no_grad()
def clip_columns(model, clip, cfg, scales, grey):
    rows, state = [], None
    for index, (left, right) in enumerate(zip(clip.left, clip.right)):
        l, r = to_tensor(left), to_tensor(right)
        result = model.step(l, r, state, k=None if state is None else cfg.k)
        state = result.state
        if index == 0:
            continue
        d = result.shown
        columns = cue_columns(l, r, d, cfg.window, scales, grey)
        gt = clip.disparity[index]
        has_truth = gt > 0
        wrong = d1_ratio(d[0, 0].numpy(), np.where(has_truth, gt, 1.0)) > 1.0
        x = np.stack([c[0, 0].numpy()[has_truth] for c in columns], 1).astype(np.float32)
        rows.append((x, wrong[has_truth]))
    return np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows])


def family_table(path: Path, make):
    if path.exists():
        with np.load(path) as data:
            return data["x"], data["wrong"]
    x, wrong = make()
    np.savez(path, x=x, wrong=wrong)
    return x, wrong


def main(cache: str, out: str, colour_report: str | None) -> None:
    grey = colour_report is not None
    torch.set_num_threads(2)
    cfg = FamilyStudyConfig()
    network = load_checkpoint(SHIPPED_CHECKPOINT)
    shipped = network.cfg.analytic
    scales = (shipped.photometric_scale, shipped.gradient_scale)
    network.eval()
    bank = TextureBank.load(cfg.texture_bank)
    folder = Path(cache)
    folder.mkdir(parents=True, exist_ok=True)
    calibration_seeds = iter(training_seeds(cfg.calibration_clips * len(FAMILIES), cfg.seed))  # the study's own split
    dev, calib = {}, {}
    for family in FAMILIES:
        seeds = [next(calibration_seeds) for _ in range(cfg.calibration_clips)]

        def run(seed_list):
            parts = [clip_columns(network, family_clip(family, s, cfg, bank), cfg, scales, grey) for s in seed_list]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

        dev[family] = family_table(folder / f"{family}-dev.npz", lambda: run(dev_seeds(family, cfg.clips)))
        calib[family] = family_table(folder / f"{family}-calibration.npz", lambda: run(seeds))
        print(family, "D1", round(float(dev[family][1].mean()), 4), flush=True)
    cx = np.concatenate([calib[f][0] for f in FAMILIES])
    cy = ~np.concatenate([calib[f][1] for f in FAMILIES])
    sub = _subsample(cy.size, cfg.max_fit_pixels, cfg.seed)
    def shipped_log_score(x):  # log(floor + e/s_e + g/s_g) from the two logged terms
        return np.log(np.exp(x[:, 0]) + np.exp(x[:, 1]) - SCORE_FLOOR)

    report = {"shipped_map": ({f: _ause(-shipped_log_score(dev[f][0]), dev[f][1]) for f in FAMILIES} if not grey
                              else json.loads(Path(colour_report).read_text())["shipped_map"]), "candidates": {}}
    for name, columns in CANDIDATES.items():
        if grey and name not in GREY_CANDIDATES:
            continue
        w = fit_logistic(cx[sub][:, columns], cy[sub])
        logits = {f: dev[f][0][:, columns] @ w[:-1] + w[-1] for f in FAMILIES}
        ause = {f: _ause(logits[f], dev[f][1]) for f in FAMILIES}
        ece = {f: calibration(1 / (1 + np.exp(-logits[f])), ~dev[f][1]).ece for f in FAMILIES}
        beats = all(ause[f] < report["shipped_map"][f] for f in FAMILIES)
        report["candidates"][name] = {"weights": w.tolist(), "ause": ause, "mean_ause": float(np.mean(list(ause.values()))),
                                      "ece": ece, "max_ece": max(ece.values()), "beats_map_on_every_family": beats}
        print(name, "beats" if beats else "does not beat", {f[:12]: (round(ause[f], 4), round(report["shipped_map"][f], 4)) for f in FAMILIES}, flush=True)
    Path(out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[4] if sys.argv[3:4] == ["--grey"] else None)
