"""confidence-drop (docs/experiments.md, lost-track-signal rerun for issue 53.5): the keyframe policy's confidence drop
re-derived with the analytic confidence, by the lost-track-signal rule: 24 cut clips (8 frames of dev flying clip 2i,
then 8 of 2i+1) and 24 uncut clips of 16 frames (48..71), 160x384 through their rig, the bundle's K=3 step with both
lost-track rules off; the drop is the threshold with as many false triggers on uncut frames as the error rule
(ratio 2, floor 6), and its 99th percentile on uncut frames beside it.

    python experiments/confidence-drop-analytic/probe.py BUNDLE TEXTURE_BANK OUT.json
"""
import json
import sys

import numpy as np

from recsm.data.sensor_effects import seen_by_rig
from recsm.data.flying import generate_flying_clip
from recsm.data.synthetic import DEV_FLYING_SEEDS
from recsm.data.texture_bank import TextureBank
from recsm_export.runtime import StreamRunner

H, W = 160, 384
bank = TextureBank.load(sys.argv[2])
runner = StreamRunner.open(sys.argv[1], providers=["cpu"], k=3, consistency_ratio=1e9, threads=2)
runner.policy.confidence_drop = float("inf")  # the rule under study off: every frame is stepped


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
    rows = signals(frames_of(DEV_FLYING_SEEDS[2 * i], 8) + frames_of(DEV_FLYING_SEEDS[2 * i + 1], 8))
    positives += [r for r in rows if r["t"] == 8]
for i in range(24):
    negatives += [r for r in signals(frames_of(DEV_FLYING_SEEDS[48 + i], 16)) if r["t"] >= 2]


def auc(pos, neg):
    pos, neg = np.asarray(pos), np.asarray(neg)
    return float(((pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()) / (pos.size * neg.size))


ratio = lambda r: r["error"] / r["base"]  # noqa: E731
drop = lambda r: r["conf_base"] / max(r["conf"], 1e-6)  # noqa: E731
today = lambda r: r["error"] > 6.0 and r["error"] > 2.0 * r["base"]  # noqa: E731
fp, tp = sum(map(today, negatives)), sum(map(today, positives))
neg_drop = sorted((drop(r) for r in negatives), reverse=True)
threshold = neg_drop[fp] if fp < len(neg_drop) else -np.inf  # drops above it: fp false triggers
result = {"positives": len(positives), "negatives": len(negatives),
          "auc_photometric_ratio": auc([ratio(r) for r in positives], [ratio(r) for r in negatives]),
          "auc_confidence_drop": auc([drop(r) for r in positives], [drop(r) for r in negatives]),
          "error_rule": {"cuts_found": tp, "false_triggers": fp},
          "drop_at_matched_false_triggers": {"threshold": threshold, "cuts_found": int(sum(drop(r) > threshold for r in positives)),
                                             "false_triggers": int(sum(drop(r) > threshold for r in negatives))},
          "cut_drop_median": float(np.median([drop(r) for r in positives])),
          "uncut_drop_p99": float(np.percentile([drop(r) for r in negatives], 99)),
          "signals": {"positives": positives, "negatives": negatives}}
with open(sys.argv[3], "w") as f:
    json.dump(result, f, indent=1)
print(json.dumps({k: v for k, v in result.items() if k != "signals"}, indent=1))
