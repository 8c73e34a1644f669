"""The shipped file's validation figures at 384x512 (the clips run 28's log validates on), for its log to be read against."""
import json, torch
from recsm.checkpoint import load_checkpoint
from recsm.data.synthetic import generate_clip
from recsm.data.flying import generate_flying_clip
from recsm.data.texture_bank import TextureBank
from recsm.training.trainer import validate, VALIDATION_SEEDS
torch.set_num_threads(1)
m = load_checkpoint("/work/main/artifacts/recsm-lite.safetensors")
bank = TextureBank.load("/work/textures")
with torch.no_grad():
    road = validate(m, [generate_clip(s, 384, 512, 10) for s in VALIDATION_SEEDS[:2]], 3)
    fly = validate(m, [generate_flying_clip(s, 384, 512, 10, bank) for s in VALIDATION_SEEDS[:2]], 3)
print(json.dumps({"validation": road, "validation_flying": fly}))
