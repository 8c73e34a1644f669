"""The shipped policy (photometric or confidence) against the photometric rule alone: D1 and keyframes on the probe's clips."""
import sys, json
import numpy as np
from recsm.data.camera import seen_by_rig
from recsm.data.flying import generate_flying_clip
from recsm.data.synthetic import DEV_FLYING_SEEDS
from recsm.data.texture_bank import TextureBank
from recsm_export.runtime import StreamRunner
from recsm_export.metrics.stereo import d1

H, W = 160, 384
bank = TextureBank.load("/work/runs/textures")
runner = StreamRunner.open(sys.argv[1], providers=["cpu"], k=3, threads=2)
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
            runner.policy.confidence_drop = 1.065 if mode == "both" else float("inf")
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
print(json.dumps(summary, indent=1))
