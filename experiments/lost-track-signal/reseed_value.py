"""Does a re-seed at the cut help? D1 on frames 8-15 of the cut clips: steps straight through against a keyframe at 8."""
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
runner = StreamRunner.open(sys.argv[1], providers=["cpu"], k=3, consistency_ratio=1e9, threads=2)
clips = lambda seed, n: seen_by_rig(generate_flying_clip(seed, H, W, n, bank))
rows = []
for i in range(24):
    a, b = clips(DEV_FLYING_SEEDS[2 * i], 8), clips(DEV_FLYING_SEEDS[2 * i + 1], 8)
    frames = list(zip(a.left, a.right)) + list(zip(b.left, b.right))
    gt = list(b.disparity); valid = list(b.valid)
    result = {}
    for mode in ("through", "reseed"):
        runner.reset()
        errs = []
        for t, (l, r) in enumerate(frames):
            if mode == "reseed" and t == 8:
                runner.reset()
            d = runner.step(l, r)
            if t >= 8:
                errs.append(d1(d, gt[t - 8], valid[t - 8]))
        result[mode] = errs
    rows.append(result)
    print(i, np.mean(result["through"]), np.mean(result["reseed"]), file=sys.stderr, flush=True)
through = np.array([r["through"] for r in rows]); reseed = np.array([r["reseed"] for r in rows])
diff = reseed.mean(1) - through.mean(1)
print(json.dumps({"d1_through_frames_8_15": float(through.mean()), "d1_reseed_frames_8_15": float(reseed.mean()),
                  "d1_through_frame_8": float(through[:, 0].mean()), "d1_reseed_frame_8": float(reseed[:, 0].mean()),
                  "paired_diff_mean": float(diff.mean()), "paired_diff_se": float(diff.std(ddof=1) / np.sqrt(len(diff))),
                  "clips_reseed_better": int((diff < 0).sum())}, indent=1))
