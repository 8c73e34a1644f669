"""confidence-drop (docs/experiments.md): the shipped policy (photometric or confidence, the drop the bundle's manifest gives)
against the photometric rule alone: D1 and keyframes on the lost-track-signal probe's clips (lost-track-signal's own check).

    python experiments/confidence-drop-analytic/policy_effect.py BUNDLE TEXTURE_BANK > OUT.json
"""
import sys, json
import numpy as np
from recsm.data.sensor_effects import seen_by_rig
from recsm.data.flying import generate_flying_clip
from recsm.data.synthetic import DEV_FLYING_SEEDS
from recsm.data.texture_bank import TextureBank
from recsm_export.runtime import StreamRunner
from recsm_export.metrics.stereo import d1

H, W = 160, 384
bank = TextureBank.load(sys.argv[2])
runner = StreamRunner.open(sys.argv[1], providers=["cpu"], k=3, threads=2)
shipped_drop = runner.policy.confidence_drop
clips = lambda seed, n: seen_by_rig(generate_flying_clip(seed, H, W, n, bank))
out = {"cut": {"both": [], "photometric": []}, "uncut": {"both": [], "photometric": []},
       "keyframes": {"cut": {"both": 0, "photometric": 0}, "uncut": {"both": 0, "photometric": 0}}}
for kind in ("cut", "uncut"):
    for i in range(24):
        if kind == "cut":
            parts = [clips(DEV_FLYING_SEEDS[2 * i], 8), clips(DEV_FLYING_SEEDS[2 * i + 1], 8)]
        else:
            parts = [clips(DEV_FLYING_SEEDS[48 + i], 16)]
        frames = [(l, r) for c in parts for l, r in zip(c.left, c.right)]
        truth = [(d, v) for c in parts for d, v in zip(c.disparity, c.valid)]
        first = 8 if kind == "cut" else 2
        for mode in ("both", "photometric"):
            runner.reset()
            runner.policy.confidence_drop = shipped_drop if mode == "both" else float("inf")
            before = runner.stats.keyframes
            scores = []
            for t, (l, r) in enumerate(frames):
                d = runner.step(l, r)
                if t >= first:
                    scores.append(d1(d, *truth[t]))
            out[kind][mode].append(float(np.mean(scores)))
            out["keyframes"][kind][mode] += runner.stats.keyframes - before - 1  # less the first frame's
        print(kind, i, out[kind]["both"][-1], out[kind]["photometric"][-1], file=sys.stderr, flush=True)
summary = {}
for kind in ("cut", "uncut"):
    both, photo = np.array(out[kind]["both"]), np.array(out[kind]["photometric"])
    diff = both - photo
    summary[kind] = {"d1_both": float(both.mean()), "d1_photometric_only": float(photo.mean()),
                     "paired_diff": float(diff.mean()), "se": float(diff.std(ddof=1) / np.sqrt(diff.size)),
                     "clips_better": int((diff < 0).sum()), "clips_worse": int((diff > 0).sum())}
summary["extra_keyframes"] = out["keyframes"]
summary["confidence_drop"] = shipped_drop
print(json.dumps(summary, indent=1))
