"""lost-track-signal (docs/experiments.md): photometric ratio against confidence drop at scene cuts."""
import json, sys
import numpy as np
from recsm.data.camera import seen_by_rig
from recsm.data.flying import generate_flying_clip
from recsm.data.synthetic import DEV_FLYING_SEEDS
from recsm.data.texture_bank import TextureBank
from recsm_export.runtime import StreamRunner

H, W = 160, 384
bank = TextureBank.load("/work/runs/textures")
runner = StreamRunner.open(sys.argv[1], providers=["cpu"], k=3, consistency_ratio=1e9, threads=2)

def frames_of(seed, n):
    clip = seen_by_rig(generate_flying_clip(seed, H, W, n, bank))
    return list(zip(clip.left, clip.right))

def signals(frames):
    runner.reset()
    rows, conf_base = [], None
    for t, (l, r) in enumerate(frames):
        base = runner.policy.baseline_error
        runner.step(l, r)
        e, c = runner.stats.last_photometric_error, float(runner.confidence.mean())
        if t >= 1:
            rows.append({"t": t, "error": e, "base": base, "conf": c, "conf_base": conf_base})
            conf_base = 0.9 * conf_base + 0.1 * c
        else:
            conf_base = c
    return rows

positives, negatives = [], []
for i in range(24):
    a, b = DEV_FLYING_SEEDS[2 * i], DEV_FLYING_SEEDS[2 * i + 1]
    rows = signals(frames_of(a, 8) + frames_of(b, 8))
    positives += [r for r in rows if r["t"] == 8]
    print("cut", i, file=sys.stderr, flush=True)
for i in range(24):
    rows = signals(frames_of(DEV_FLYING_SEEDS[48 + i], 16))
    negatives += [r for r in rows if r["t"] >= 2]
json.dump({"positives": positives, "negatives": negatives}, open("/work/runs/lts/signals.json", "w"), indent=1)

def auc(pos, neg):
    pos, neg = np.asarray(pos), np.asarray(neg)
    return float(((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (pos.size * neg.size))

ratio = lambda r: r["error"] / r["base"]
drop = lambda r: r["conf_base"] / max(r["conf"], 1e-6)
today = lambda r: r["error"] > 6.0 and r["error"] > 2.0 * r["base"]
fp = sum(map(today, negatives)); tp = sum(map(today, positives))
neg_drop = sorted((drop(r) for r in negatives), reverse=True)
threshold = neg_drop[fp] if fp < len(neg_drop) else -np.inf  # scores above it: fp false triggers
conf_tp = sum(drop(r) > threshold for r in positives); conf_fp = sum(drop(r) > threshold for r in negatives)
print(json.dumps({"positives": len(positives), "negatives": len(negatives),
                  "auc_photometric_ratio": auc([ratio(r) for r in positives], [ratio(r) for r in negatives]),
                  "auc_confidence_drop": auc([drop(r) for r in positives], [drop(r) for r in negatives]),
                  "today_rule": {"cuts_found": tp, "false_triggers": fp},
                  "confidence_at_matched_false_triggers": {"threshold": threshold, "cuts_found": int(conf_tp), "false_triggers": int(conf_fp)},
                  "cut_ratio_median": float(np.median([ratio(r) for r in positives])),
                  "cut_drop_median": float(np.median([drop(r) for r in positives])),
                  "uncut_ratio_p99": float(np.percentile([ratio(r) for r in negatives], 99)),
                  "uncut_drop_p99": float(np.percentile([drop(r) for r in negatives], 99))}, indent=1))
