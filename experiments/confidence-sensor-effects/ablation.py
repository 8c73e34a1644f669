"""Which sensor effect of the training rig hides the wrong pixels from the photometric cue (docs/experiments.md,
confidence-sensor-effects). The no-camera family's dev clips, seen by rigs with one effect on at a time.

python experiments/confidence-sensor-effects/ablation.py OUT.json
"""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import torch

from recsm.data.flying import generate_flying_clip
from recsm.data.sensor_effects import MATCHED_RIG, CameraSettings, seen_by_rig
from recsm.data.synthetic import generate_clip
from recsm.data.texture_bank import TextureBank
from recsm.evaluation.confidence_families import FamilyStudyConfig, PixelTable, _ause, clip_table, dev_seeds, log_score
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint
from recsm.model.network import RecSM

NEUTRAL = CameraSettings(exposure=(1.0, 1.0), view_gain_spread=0.0, colour_balance=0.0, gamma=(1.0, 1.0), blur_probability=0.0,
                         vignetting=(0.0, 0.0), read_noise=(0.0, 0.0), shot_noise=(0.0, 0.0), jpeg_probability=0.0)
TRAINING = CameraSettings()
ONE_EFFECT = {
    "gain and colour balance": dict(exposure=TRAINING.exposure, view_gain_spread=TRAINING.view_gain_spread, colour_balance=TRAINING.colour_balance),
    "gamma": dict(gamma=TRAINING.gamma),
    "blur": dict(blur_probability=TRAINING.blur_probability, blur_sigma=TRAINING.blur_sigma),
    "vignetting": dict(vignetting=TRAINING.vignetting),
    "noise": dict(read_noise=TRAINING.read_noise, shot_noise=TRAINING.shot_noise),
    "jpeg": dict(jpeg_probability=TRAINING.jpeg_probability, jpeg_quality=TRAINING.jpeg_quality),
}
VARIANTS = {"none": None, **{k: dataclasses.replace(NEUTRAL, **v) for k, v in ONE_EFFECT.items()},
            "training rig": TRAINING, "matched rig": MATCHED_RIG}


def main(out: str) -> None:
    torch.set_num_threads(2)
    cfg = FamilyStudyConfig()
    network = load_checkpoint(SHIPPED_CHECKPOINT)
    shipped = network.cfg.analytic
    model = RecSM(dataclasses.replace(network.cfg, confidence_map="head"))
    model.load_state_dict(network.state_dict())
    model.eval()
    bank = TextureBank.load(cfg.texture_bank)
    seeds = dev_seeds("no-camera", cfg.clips)
    scenes = [generate_flying_clip(s, cfg.height, cfg.width, cfg.frames, bank) if s % 2 else
              generate_clip(s, cfg.height, cfg.width, cfg.frames, bank=bank) for s in seeds]
    results = {}
    for name, rig in VARIANTS.items():
        table = PixelTable.concatenate([clip_table(model, clip if rig is None else seen_by_rig(clip, rig), cfg) for clip in scenes])
        t = table.where(table.has_truth)
        logit = shipped.logit_offset + shipped.logit_scale * log_score(t, "fixed", (shipped.photometric_scale, shipped.gradient_scale))
        results[name] = {"d1": float(t.wrong.mean()), "e_correct": float(t.photometric[~t.wrong].mean()),
                         "e_wrong": float(t.photometric[t.wrong].mean()),
                         "e_ratio": float(t.photometric[t.wrong].mean() / t.photometric[~t.wrong].mean()),
                         "ause_analytic": _ause(logit, t.wrong), "ause_head": _ause(t.head_logit, t.wrong)}
        print(name, {k: round(v, 4) for k, v in results[name].items()}, flush=True)
    with open(out, "w") as f:
        json.dump({"seeds": seeds, "variants": results}, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1])
