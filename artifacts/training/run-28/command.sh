# 28) session 21: the shipped recipe (run 24's flags) from the shipped weights, on larger frames. Every earlier run
#     trained on 144x320 crops (1/16: a 9x20 grid) cut from 256x512 clips, while the real clips are 384x512 and the
#     shipped file scores 39 % D1 on unseen-photograph clips at 384x512 against 29 % at 160x384. This run's pool is
#     generated at 384x512 (--clip-size, new) and it trains on 320x448 crops, batch 2 (1.2x the pixels per batch).
#     A fresh pool (seed 28).
recsm-train --preset lite --k 3 --steps 1000 --batch-size 2 --crop 320 448 --clip-size 384 512 \
    --init-from main/artifacts/recsm-lite.safetensors \
    --seed 28 --pool-clips 240 --eval-every 500 --checkpoint-every 50 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 5e-5 --occluded-weight 1.0 \
    --out runs/lite-v28
