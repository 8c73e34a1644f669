"""Seed +-0.01 px over 30 frames at 384x512 on unseen-bank flying dev clips, for several checkpoints:
p99 gap of what is shown at the last frame, the worst frame, and the clip's D1 (frames 1..29)."""
import json, sys
import numpy as np, torch
from recsm.checkpoint import load_checkpoint
from recsm.data.texture_bank import TextureBank
from recsm.dev_set import DevSetConfig, dev_clips
from recsm.evaluation import to_tensor
from recsm import metrics

torch.set_num_threads(int(sys.argv[1]))
clips = int(sys.argv[2])
paths = sys.argv[3:]
models = {p: load_checkpoint(p) for p in paths}
bank = TextureBank.load("/work/textures-unseen2")
cfg = DevSetConfig(flying_clips=clips, road_clips=0, frames=30, height=384, width=512, stability_clips=0)
out = {p: [] for p in paths}
with torch.no_grad():
    for kind, clip in dev_clips(cfg, bank):
        for p, m in models.items():
            rng = np.random.default_rng(clip.seed)
            l0, r0 = to_tensor(clip.left[0]), to_tensor(clip.right[0])
            a = m.keyframe(l0, r0)
            b = a + torch.from_numpy(rng.uniform(-0.01, 0.01, a.shape).astype(np.float32))
            gaps, d1s = [], []
            for i in range(1, len(clip)):
                l, r = to_tensor(clip.left[i]), to_tensor(clip.right[i])
                ra, rb = m.step(l, r, a), m.step(l, r, b)
                gaps.append(float(np.percentile((ra.shown - rb.shown).abs().numpy(), 99)))
                d1s.append(metrics.d1(ra.shown[0, 0].numpy(), clip.disparity[i], clip.valid[i]))
                a, b = ra.state, rb.state
            out[p].append({"seed": int(clip.seed), "gap_last": gaps[-1], "gap_worst": max(gaps), "d1": float(np.nanmean(d1s)),
                           "d1_first10": float(np.nanmean(d1s[:10])), "gaps": gaps})
        print(clip.seed, {p.split("/")[-2]: (round(out[p][-1]["gap_last"], 4), round(out[p][-1]["gap_worst"], 3), round(out[p][-1]["d1"], 4)) for p in paths}, flush=True)
for p in paths:
    rows = out[p]
    print(p, "gap_last median", np.median([r["gap_last"] for r in rows]), "max", max(r["gap_last"] for r in rows),
          "gap_worst median", np.median([r["gap_worst"] for r in rows]), "mean D1", np.mean([r["d1"] for r in rows]),
          "first10", np.mean([r["d1_first10"] for r in rows]))
json.dump(out, open("/work/runs/probe27/long_seed2.json", "w"), indent=1)
