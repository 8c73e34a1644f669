"""Scratch (issue 37): zero-shot winner-take-all D1 of feature maps at 1/4 and 1/8 on dev clips' first frames:
the ImageNet Lite0 trunk on the half-size image (the cpu preset's taps) or on the full-size image, and the trained
FPN outputs of the shipped lite file and run 30. Cosine correlation, disparity 0..192 at the map's stride."""
import sys, numpy as np, torch, torch.nn.functional as F
from recsm.model.checkpoint import load_checkpoint, SHIPPED_CHECKPOINT
from recsm.model.efficientnet_lite0 import Lite0Trunk, load_imagenet_weights
from recsm.data.texture_bank import TextureBank
from recsm.evaluation.dev_set import DevSetConfig, dev_clips
from recsm.evaluation.metrics import d1
torch.set_num_threads(2)
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1) * 255
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1) * 255
trunk = Lite0Trunk(5, (0, 1, 2, 3, 4, 5)).eval(); load_imagenet_weights(trunk)
models = {"lite": load_checkpoint(str(SHIPPED_CHECKPOINT)).eval(), "run30": load_checkpoint(sys.argv[1]).eval()}

def wta(fl, fr, stride):
    fl, fr = F.normalize(fl, dim=1), F.normalize(fr, dim=1)
    D = 192 // stride
    cost = torch.full((D + 1,) + fl.shape[2:], -2.0)
    for d in range(D + 1):
        cost[d, :, d:] = (fl[0, :, :, d:] * fr[0, :, :, : fl.shape[3] - d]).sum(0) if d else (fl[0] * fr[0]).sum(0)
    disp = cost.argmax(0).float() * stride
    return disp.repeat_interleave(stride, 0).repeat_interleave(stride, 1).numpy()

def maps(left, right):
    out = {}
    x = torch.cat([left, right]); xn = (x - MEAN) / STD
    with torch.no_grad():
        half = trunk(F.avg_pool2d(xn, 2)); full = trunk(xn)
        out["imagenet half b0 (1/4, 16ch)"] = (half[0], 4); out["imagenet full b2 (1/4, 24ch)"] = (full[2], 4)
        out["imagenet half b2 (1/8, 24ch)"] = (half[2], 8); out["imagenet full b4 (1/8, 40ch)"] = (full[4], 8)
        for name, m in models.items():
            f = m.features((x - m.mean) / m.std)
            out[f"{name} fpn large (1/4)"] = (f["large"], 4); out[f"{name} fpn medium (1/8)"] = (f["medium"], 8)
    return out

cfg = DevSetConfig(flying_clips=48, road_clips=48, stability_clips=0)
bank = TextureBank.load("/work/runs/textures")
rows = {}
for kind, clip in dev_clips(cfg, bank):
    t = lambda a: torch.from_numpy(a[0]).permute(2, 0, 1)[None].float()
    for name, (f, s) in maps(t(clip.left), t(clip.right)).items():
        pred = wta(f[:1], f[1:], s)
        rows.setdefault((kind, name), []).append(100 * d1(pred, clip.disparity[0], clip.valid[0]))
for kind in ("flying", "road"):
    ref = np.array(rows[(kind, "imagenet half b0 (1/4, 16ch)")]); ref8 = np.array(rows[(kind, "imagenet half b2 (1/8, 24ch)")])
    for (k, name), v in rows.items():
        if k != kind: continue
        v = np.array(v); base = ref if "1/4" in name else ref8
        diff = v - base
        print(f"{kind:6s} {name:32s} WTA D1 {v.mean():6.2f} %  vs half-size tap {diff.mean():+6.2f} ± {diff.std(ddof=1)/np.sqrt(len(diff)):.2f} ({len(v)} clips)")
