# 24) session 17: run 13's recipe (no iterated contexts) under the shipped configuration (colour-guided upsampling
#     and the photometric term on the shown output, which the loss supervises beside the state), from the shipped
#     weights at half run 13's peak learning rate; a fresh pool (seed 24). The one full-network run of the shipped
#     configuration without --context-iterations, so runs 21 and 23 can be read against it.
recsm-train --preset lite --k 3 --steps 2400 --batch-size 4 --crop 144 320 --init-from main/artifacts/recsm-lite.safetensors \
    --seed 24 --pool-clips 240 --eval-every 400 --checkpoint-every 50 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 5e-5 --occluded-weight 1.0 \
    --out runs/lite-v24
