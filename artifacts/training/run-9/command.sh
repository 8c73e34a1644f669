# run 9 (not shipped): 1000 steps from the shipped weights (coarse state), no settle term (1839 s)
recsm-train --preset lite --k 3 --steps 1000 --batch-size 4 --crop 144 320 --init-from artifacts/recsm-lite.safetensors --seed 8 \
    --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 --flying-fraction 0.6 \
    --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects --static-probability 0.15 \
    --consistency-weight 2.0 --consistency-noise 0.5 --out /work/runs/run9
