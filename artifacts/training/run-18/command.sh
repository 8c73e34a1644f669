# run 18: run 16's weights (lite-detail: the DOM with the full-resolution detail and the MREMs trained 1500 steps on
# run 13's backbone and keyframe head) with the convex upsampler's fixed joint-bilateral term (--upsample-guidance 2,
# the weight picked on the held-out flying dev clips before any training: docs/design-notes.md); everything trained
# at half run 13's learning rate, so the backbone and the keyframe head adapt gently (run 15 trained everything at
# 1e-4 from run 13 and its keyframe estimate drifted); fresh pool seed 18.
recsm-train --preset lite-detail --upsample-guidance 2.0 --k 3 --steps 2500 --batch-size 4 --crop 144 320 \
    --init-from /work/runs/run16/model.safetensors \
    --seed 18 --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 5e-5 --occluded-weight 1.0 \
    --out /work/runs/run18
# Session 12: started 19:11 UTC, still training when the session ended (checkpoints every 100 steps in /work/runs/run18;
# resume with this command plus --resume). train_log.jsonl here is the log up to the commit. Not evaluated with recsm-eval yet;
# decision data so far (held-out flying dev clips 650001-650004, /work/runs/probe15/dev.py): the shipped weights 29.24 %,
# step 500 31.36 %, step 1000 28.56 %, step 1500 29.05 % D1; trainer validation road / flying 0.95 / 15.6 (500),
# 1.83 / 14.8 (1000), 1.53 / 17.9 (1500).
