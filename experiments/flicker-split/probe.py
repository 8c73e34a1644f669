"""Scratch (issue 37): noisy-still flicker of the shipped file, shown output vs state vs terms off. Reported only."""
import dataclasses, sys, numpy as np, torch
from recsm.model.checkpoint import load_checkpoint
from recsm.model.network import RecSM, StepResult
from recsm.data.aloe import aloe_clip, find_aloe
from recsm.evaluation.stability import noisy_still_flicker
torch.set_num_threads(2)
clip = aloe_clip(find_aloe(None))
base = load_checkpoint(sys.argv[1])
class ShowState(RecSM):
    def step(self, *a, **kw):
        r = super().step(*a, **kw); return StepResult(r.state, r.state)
variants = {"shipped (shown)": (RecSM, {}), "its state": (ShowState, {}),
            "photometric off": (RecSM, {"upsample_photometric": 0.0}),
            "photometric and guidance off": (RecSM, {"upsample_photometric": 0.0, "upsample_guidance": 0.0})}
for name, (cls, change) in variants.items():
    m = cls(dataclasses.replace(base.cfg, **change)); m.load_state_dict(base.state_dict()); m.eval()
    with torch.no_grad():
        r = noisy_still_flicker(m, clip)
    print(f"{name:32s} RecSM p99 {r['recsm_p99_mean']:.3f} px   SGBM {r['sgbm_p99_mean']:.3f} px", flush=True)
