# 26) session 19: run 24's recipe (the shipped configuration, no iterated contexts) from the shipped weights, with
#     the weights' running mean kept from step 500 on, every 20 steps (--average-from, new). Session 19's probe had
#     averaged the checkpoints runs 23 and 24 saved: on the dev clips painted with training's photographs and on the
#     road clips that mean moved D1 by about half a point (within about one standard error), on the clips painted
#     with unseen photographs not at all; this run makes such a mean with recsm-train itself. 1000 steps to fit a
#     session (this machine ran at 3.4 s/step, about twice run 24's); a fresh pool (seed 26). 3441 s.
recsm-train --preset lite --k 3 --steps 1000 --batch-size 4 --crop 144 320 --init-from main/artifacts/recsm-lite.safetensors \
    --seed 26 --pool-clips 240 --eval-every 400 --checkpoint-every 50 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 5e-5 --occluded-weight 1.0 \
    --average-from 500 --average-every 20 --out runs/lite-v26
