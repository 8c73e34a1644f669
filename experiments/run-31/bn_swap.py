"""Scratch (issue 37): is run 31's flying swing (trainer validation 21.9 % at step 600, 62.5 % at 900) in the
batch-norm running statistics? Closed-loop D1 on the first N dev flying clips, step 900's weights with step 600's
running statistics put back (all of them, or the trunk's only)."""
import sys, copy, numpy as np, torch
from recsm.model.checkpoint import load_checkpoint
from recsm.data.texture_bank import TextureBank
from recsm.evaluation.dev_set import DevSetConfig, dev_clips
from recsm.evaluation.closed_loop import run_closed_loop
from recsm.evaluation.metrics import d1
torch.set_num_threads(2)
a, b = load_checkpoint(sys.argv[2]), load_checkpoint(sys.argv[3])
def swapped(prefix):
    m = copy.deepcopy(b); sa = a.state_dict()
    with torch.no_grad():
        for name, t in m.state_dict().items():
            if name.startswith(prefix) and ("running_mean" in name or "running_var" in name):
                t.copy_(sa[name])
    return m
models = {"600": a, "900": b, "900 + 600's BN stats": swapped(""), "900 + 600's trunk BN stats": swapped("features.trunk"),
          "900 + 600's feature BN stats": swapped("features")}
rows = {k: [] for k in models}
for kind, clip in dev_clips(DevSetConfig(flying_clips=int(sys.argv[1]), road_clips=0, stability_clips=0), TextureBank.load("/work/runs/textures")):
    for k, m in models.items():
        loop = run_closed_loop(m, clip)
        rows[k].append(100 * np.nanmean([d1(loop[i], clip.disparity[i], clip.valid[i]) for i in range(1, len(clip))]))
for k, r in rows.items():
    print(f"{k:30s} closed loop D1 {np.mean(r):6.2f} %   per clip " + " ".join(f"{v:.0f}" for v in r))
