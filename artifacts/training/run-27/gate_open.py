"""How far run 27's reseed gate opens on unseen-bank dev clips (384x512, frames 1..9 of the closed loop)."""
import numpy as np, torch
from recsm.checkpoint import load_checkpoint
from recsm.data.texture_bank import TextureBank
from recsm.dev_set import DevSetConfig, dev_clips
from recsm.evaluation import to_tensor

torch.set_num_threads(1)
m = load_checkpoint("/work/runs/lite-v27/model.safetensors")
opened = []
gate = m.mrems[0].reseed
gate.register_forward_hook(lambda mod, args, out: opened.append(torch.sigmoid(mod.gate(mod.body(torch.cat([
    __import__("recsm.correlation", fromlist=["x"]).residual_cost_volume(args[0], args[1], mod.radius),
    __import__("recsm.correlation", fromlist=["x"]).residual_cost_volume(args[0], args[2], mod.radius),
    (args[2] - args[1]) / (4.0 * mod.radius)], 1)))).flatten().numpy()))
bank = TextureBank.load("/work/textures-unseen2")
cfg = DevSetConfig(flying_clips=4, road_clips=0, frames=10, height=384, width=512, stability_clips=0)
with torch.no_grad():
    for kind, clip in dev_clips(cfg, bank):
        state = None
        for i in range(len(clip)):
            state = m.step(to_tensor(clip.left[i]), to_tensor(clip.right[i]), state).state
g = np.concatenate(opened)
print("gate: mean %.4f  p50 %.4f  p99 %.4f  max %.4f  share > 0.5: %.5f" % (g.mean(), np.median(g), np.percentile(g, 99), g.max(), (g > 0.5).mean()))
