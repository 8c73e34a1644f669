#!/usr/bin/env bash
# The recipe of artifacts/recsm-lite.safetensors (preset lite, K = 3): the eight recsm-train runs of the shipped chain
# (1, 2, 3, 4, 5, 6, 10, 13), each starting from the previous run's weights, then the config switch that turns on the
# convex upsampler's two parameter-free terms (upsample_guidance=2, upsample_photometric=32) on run 13's weights.
#
#     bash artifacts/recipe.sh        # from the repository root, the package installed: pip install -e '.[export,textures]'
#
# Time: about 10 h of training on 2 CPU cores (2 threads): 36,556 s in the original runs (per run below), plus about
# 2 minutes per run to generate its clip pool. CPU only; no GPU was used.
# Output: runs/recipe/run-N/ per run (model.safetensors, model_stepS.safetensors at each validation, train_log.jsonl,
# train_state.safetensors), and the result, runs/recipe/recsm-lite.safetensors.
# A run that was killed continues with its own command, --init-from (and --reinitialise) replaced by --resume.
#
# What comes out is the recipe, not the shipped bits:
# - torch's CPU kernels and thread scheduling are not bit-reproducible, so the sha256 will differ from the shipped
#   file's (93ca9da103f0c459...) and the figures by run-to-run noise.
# - Runs 1-6 trained earlier forms of the lite architecture, which today's code no longer builds: runs 1-2 had the DOM
#   at 1/2 with bilinear upsampling, runs 1-3 aggregated SCS 2 and 3 at full width, runs 1-4 had no image-only DOM
#   blocks, and runs 1-6 fed the full-resolution state back (the shipped chain switched run 6's weights to the coarse
#   state, without retraining, before run 10). Here every run builds today's lite preset, so only the data, seeds,
#   schedules and frozen/reinitialised modules are the original ones. The original logs: artifacts/training-logs.tar.xz (training/run-N/);
#   the commands as they were run: git show 9f0a4cf:artifacts/training/run-N/command.sh.
# - Every run here predates the upsampler's two fixed terms, which the lite preset now has on: each run passes
#   --upsample-guidance 0 --upsample-photometric 0 to train as it was trained (with the photometric term on, the loss
#   would also supervise the shown output). The terms have no parameters; the last step below switches them on.
# - Runs 6, 10 and 13 paint clips with photographs from a texture bank built on first use in runs/textures from what
#   is installed (OpenCV's sample data, the system's backgrounds and wallpapers folders, scikit-image's data; see
#   recsm/data/texture_bank.py). The shipped chain's bank held 138 photographs of opencv-doc, scikit-image, gnome-backgrounds,
#   mate-backgrounds, ukui-wallpapers and plasma-workspace-wallpapers; other installed packages give another bank, and
#   other clips. runs/textures/bank.json lists what was taken.
set -euo pipefail

if [ ! -f pyproject.toml ] || [ ! -d artifacts ] || [ ! -d recsm ]; then
    echo "run this from the repository root: bash artifacts/recipe.sh" >&2
    exit 1
fi
mkdir -p runs/recipe

# Run 1: from scratch, 1600 steps on 160 road clips (seed 0). 5127 s.
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 1600 --batch-size 4 --crop 144 320 \
    --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2 \
    --out runs/recipe/run-1

# Run 2: fine-tune on 160 new clips (seed 1), a fresh 800-step schedule. About 2060 s.
# The shipped chain's run 2 was stopped after its step 735 and run 3 started from its last checkpoint, step 700's
# weights. Here it runs all 800 steps and run 3 starts from step 800's: the schedule's last 100 steps, at its lowest
# learning rates, are the difference (about 5 minutes more).
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 800 --batch-size 4 --crop 144 320 \
    --init-from runs/recipe/run-1/model.safetensors --seed 1 \
    --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2 \
    --out runs/recipe/run-2

# Run 3: 3200 steps on 160 new clips (seed 2); in the shipped chain, the first run of the DOM at 1/4 with convex
# upsampling and the correlation volume looked up per SCS. 6001 s.
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 3200 --batch-size 4 --crop 144 320 \
    --init-from runs/recipe/run-2/model.safetensors --seed 2 \
    --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2 \
    --out runs/recipe/run-3

# Run 4: SCS 2 and 3 (half SCS 1's aggregation width) start fresh and are the only modules trained; the backbone,
# SCS 1, the shared DOM and the keyframe head stay run 3's (batch-norm statistics too). 160 new clips (seed 3). 3140 s.
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 3600 --batch-size 4 --crop 144 320 \
    --init-from runs/recipe/run-3/model.safetensors --reinitialise mrems.1 --reinitialise mrems.2 \
    --train-only mrems.1 --train-only mrems.2 --seed 3 \
    --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2 \
    --out runs/recipe/run-4

# Run 5: the DOM (its first four dilated blocks on the image alone, once per frame) starts fresh and trains with the
# three MREMs; the backbone and the keyframe head stay run 4's. 160 new clips (seed 4). 3524 s.
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 3400 --batch-size 4 --crop 144 320 \
    --init-from runs/recipe/run-4/model.safetensors --reinitialise dom --train-only dom --train-only mrems --seed 4 \
    --pool-clips 160 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --out runs/recipe/run-5

# Run 6: real image statistics, every module trained: 240 clips, 75 % of them flying objects painted with photographs
# (builds the texture bank on first use), per-view camera effects, 15 % still sequences, the contraction term
# (weight 2, context noise +-0.5 px). 6588 s.
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 3600 --batch-size 4 --crop 144 320 \
    --init-from runs/recipe/run-5/model.safetensors --seed 6 \
    --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.75 --texture-bank runs/textures --camera-effects --static-probability 0.15 \
    --consistency-weight 2.0 --consistency-noise 0.5 \
    --out runs/recipe/run-6

# Run 10: sequences of 4 frames, a gentler plateau (peak learning rate 1e-4), the contraction term at weight 4 on
# +-0.25 px, 25 % still sequences, photographs on half the road clips. The shipped chain started it from run 6's
# weights switched to the coarse recursion state, which is today's lite preset. 5034 s.
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 1800 --batch-size 4 --crop 144 320 \
    --init-from runs/recipe/run-6/model.safetensors --seed 10 --sequence-length 4 \
    --pool-clips 240 --eval-every 600 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.6 --road-photo-fraction 0.5 --texture-bank runs/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 \
    --out runs/recipe/run-10

# Run 13: occluded pixels supervised (weight 1: the left border's band and the left-only pixels beside objects, which
# real ground truth scores), 70 % flying-objects clips, run 10's plateau and contraction term. 5082 s.
recsm-train --preset lite --upsample-guidance 0 --upsample-photometric 0 --k 3 --steps 3000 --batch-size 4 --crop 144 320 \
    --init-from runs/recipe/run-10/model.safetensors --seed 13 \
    --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank runs/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --out runs/recipe/run-13

# The config switch: run 13's weights, unchanged, with the colour-guided term (session 12) and the photometric term on
# the shown output (session 14) switched on. Neither has parameters, so the state dict loads as it is.
python - <<'PY'
import dataclasses

from safetensors import safe_open

from recsm.model.checkpoint import load_checkpoint, save_checkpoint
from recsm.model.network import RecSM

source = "runs/recipe/run-13/model.safetensors"
target = "runs/recipe/recsm-lite.safetensors"
trained = load_checkpoint(source)
with safe_open(source, framework="pt") as f:
    kept = {k: v for k, v in (f.metadata() or {}).items() if k in ("train_config", "train_step")}
model = RecSM(dataclasses.replace(trained.cfg, upsample_guidance=2.0, upsample_photometric=32.0))
model.load_state_dict(trained.state_dict())
kept["config_switched"] = ("upsample_guidance 0 -> 2.0 and upsample_photometric 0 -> 32.0 (parameter-free; the photometric "
                           "term on the shown output only, the recursion's state unchanged); the weights are run 13's, unchanged")
save_checkpoint(model, target, kept)
print(f"written {target}")
PY

# The confidence head (session 31, run c3), trained on the frozen network: every other tensor stays the file's, bit for
# bit. Then (session 32) its logit calibrated by Platt scaling on 32 further generated clips (the training seeds after
# the 320, neither trained on nor held out). Today's defaults do both in one run (--calibration-clips 32).
recsm-textures runs/textures
recsm-train-confidence --out runs/recipe/confidence3 --texture-bank runs/textures --clips 320 --cache-every 2 \
    --held-out-clips 64 --calibration-clips 0 --checkpoint runs/recipe/recsm-lite.safetensors
recsm-train-confidence --out runs/recipe/confidence3-calibrated --texture-bank runs/textures --steps 0 --clips 320 \
    --cache-every 2 --held-out-clips 64 --calibration-clips 32 --checkpoint runs/recipe/confidence3/model.safetensors
cp runs/recipe/confidence3-calibrated/model.safetensors runs/recipe/recsm-lite.safetensors
