# run 1: from scratch, 1600 steps (5127 s), the first lite architecture (DOM at 1/2, bilinear)
recsm-train --preset lite --k 3 --steps 1600 --batch-size 4 --crop 144 320 \
    --out /work/runs/lite-v1 --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2
