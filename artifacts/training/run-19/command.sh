# run 19: continues run 18 (lite-detail + the colour-guided upsampling, everything trained) with a fresh pool
# (seed 19) and more road scenes (flying fraction 0.6, run 18: 0.7): on held-out road dev seeds run 18 kept the
# shipped accuracy, but it can settle on a wrong match of a periodic wall texture; everything trained at 5e-5.
recsm-train --preset lite-detail --upsample-guidance 2.0 --k 3 --steps 2800 --batch-size 4 --crop 144 320 \
    --init-from /work/runs/run18/model.safetensors \
    --seed 19 --pool-clips 240 --eval-every 400 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.6 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 5e-5 --occluded-weight 1.0 \
    --out /work/runs/run19
# Session 13: 7200 s on this 2-core CPU machine (about 1.5 s/step alone; much slower while probes and tests ran beside it).
# Not shipped. recsm-eval --checkpoint /work/runs/run19/model.safetensors --out eval-report.json --threads 2 (69 s):
# generated seeds K=1/2/3 D1 2.96/1.19/0.96 % (run 18's stuck clip recovers: 1.07 %), Aloe 22.80/19.00/18.05 % (shipped
# 23.98/19.07/17.27), EPE K=1/K=3 3.58/3.19, GT-seeded last 10 18.34 %; seed +-0.01 px at frame 30 Aloe 0.0076 px (the
# first run to meet <= 0.05 there), but one frame 10 times Aloe 2.45 px and generated 0.18 px (target 0.05: broken).
# The step-1800 snapshot: generated K=3 0.99 %, Aloe K=3 17.73 %, seed Aloe 0.0095 px, still frames Aloe 1.15 / generated 0.14 px.
