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
# Session 12: 9451 s on this 2-core CPU machine (1.4-1.8 s/step alone; much slower while reports were regenerated beside it).
# Not shipped. recsm-eval --checkpoint /work/runs/run18/model.safetensors --out eval-report.json --threads 2 (75 s):
# generated seeds K=1/2/3 D1 4.82/3.54/3.14 % (target K=3 <= 2: broken, the shipped file 1.04); Aloe 23.50/18.48/16.73 %
# (shipped 23.98/19.07/17.27), GT-seeded last 10 16.85 %, seed perturbation Aloe 0.13 px, still frame Aloe 0.12 px but
# generated 0.35 px (target 0.05: broken). Dev flying clips D1: shipped 29.24 %; steps 500/1000/1500/2000: 31.36/28.56/29.05/28.82 %.
