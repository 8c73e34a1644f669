"""confidence-cues (docs/experiments.md): the real clip accepts or refuses the adopted candidate (texture+distinctiveness,
its weights as cues.py fitted them on the generated calibration clips), beside the shipped map. Aloe closed loop at K=3 in
torch, frames 1-29, recsm-eval's confidence report.

python experiments/confidence-cues/aloe_accept.py experiments/confidence-cues/cues.json ALOE_DIR OUT.json
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from cues import CANDIDATES, cue_columns  # noqa: E402

from recsm.data.aloe import aloe_clip  # noqa: E402
from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width  # noqa: E402
from recsm.evaluation.closed_loop import to_tensor  # noqa: E402
from recsm.evaluation.confidence_report import confidence_clip_report  # noqa: E402
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint  # noqa: E402

NAME = "texture+distinctiveness"
weights = np.array(json.loads(Path(sys.argv[1]).read_text())["candidates"][NAME]["weights"])
columns = CANDIDATES[NAME]
torch.set_num_threads(2)
network = load_checkpoint(SHIPPED_CHECKPOINT).eval()
shipped = network.cfg.analytic
scales = (shipped.photometric_scale, shipped.gradient_scale)
clip = aloe_clip(sys.argv[2])
predictions, candidate, analytic, state = [], [], [], None
with torch.no_grad():
    for left, right in zip(clip.left, clip.right):
        l, r = to_tensor(left), to_tensor(right)
        result = network.step(l, r, state, k=None if state is None else 3)
        state = result.state
        x = torch.cat([cue_columns(l, r, result.shown, shipped.window, scales)[c] for c in columns], 1)[0].numpy()
        logit = np.tensordot(weights[:-1], x, axes=1) + weights[-1]
        predictions.append(result.shown[0, 0].numpy())
        candidate.append(1 / (1 + np.exp(-logit)))
        analytic.append(result.confidence[0, 0].numpy())
sgbm = np.stack([sgbm_disparity(sgbm_for_width(clip.left.shape[2]), a, b) for a, b in zip(clip.left, clip.right)])
predictions = np.stack(predictions)
keys = ("d1_all", "d1_at_sgbm_density", "d1_at_85", "ause", "ece", "d1_top_10", "d1_top_25")
out = {"weights": weights.tolist()}
for name, confidences in ((NAME, candidate), ("analytic (shipped)", analytic)):
    row = confidence_clip_report(predictions, np.stack(confidences).astype(np.float32), clip, sgbm)
    out[name] = {k: row[k] for k in keys}
    out[name]["sgbm"] = row["sgbm"]
    print(name, {k: row[k] for k in keys}, flush=True)
Path(sys.argv[3]).write_text(json.dumps(out, indent=1, default=float))
