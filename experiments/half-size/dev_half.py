"""Scratch (issue 37, session 25): a checkpoint at half size on recsm-compare's dev set (D1 only), paired with the
shipped file's per-clip figures stored by an earlier recsm-compare run on the same dev set, bank and file."""
import sys, json, time
import numpy as np, torch
sys.path.insert(0, "/work/runs/half")
from recsm.model.checkpoint import load_checkpoint
from recsm.data.texture_bank import TextureBank, file_sha256
from recsm.evaluation.dev_set import DevSetConfig, dev_clips, clip_d1, paired_difference
from probe_half_model import HalfSize

ckpt, stored, out = sys.argv[1], sys.argv[2], sys.argv[3]
threads = int(sys.argv[4]) if len(sys.argv) > 4 else 1
torch.set_num_threads(threads)
ref = json.load(open(stored))
assert ref["checkpoint_sha256"]["artifacts/recsm-lite.safetensors"] == file_sha256("/work/main/artifacts/recsm-lite.safetensors")
bank_dir = "/work/runs/textures"
assert ref["texture_bank"]["bank_json_sha256"] == file_sha256(f"{bank_dir}/bank.json")
cfg = DevSetConfig(**ref["dev_set"])
trained = load_checkpoint(ckpt)
model = HalfSize(trained.cfg); model.load_state_dict(trained.state_dict()); model.eval()
bank = TextureBank.load(bank_dir) if hasattr(TextureBank, "load") else TextureBank(bank_dir)
rows = {"flying": [], "road": []}
t0 = time.time()
with torch.no_grad():
    for kind, clip in dev_clips(cfg, bank):
        rows[kind].append(clip_d1(model, clip))
        if len(rows[kind]) % 20 == 0: print(kind, len(rows[kind]), f"{time.time() - t0:.0f} s", flush=True)
lite = ref["checkpoints"][0]
res = {"checkpoint": ckpt, "half_size": True, "seconds": time.time() - t0, "flying_d1": rows["flying"], "road_d1": rows["road"]}
for kind in ("flying", "road"):
    v, r = np.array(rows[kind]), np.array(lite[f"{kind}_d1"])
    pd = paired_difference(v, r)
    res[f"{kind}_vs_shipped"] = pd.__dict__
    print(f"{kind}: half {100*v.mean():.2f} %, shipped {100*r.mean():.2f} %, diff {pd.mean:+.2f} ± {pd.standard_error:.2f} ({pd.worse_clips} of {pd.clips} worse)")
json.dump(res, open(out, "w"), indent=1)
