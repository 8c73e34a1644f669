# run 6 (the shipped weights, run with recursion_state="coarse"): real image statistics, every module trained (6588 s)
recsm-train --preset lite --k 3 --steps 3600 --batch-size 4 --crop 144 320 --out /work/runs/lite-v6 \
    --init-from /work/runs/lite-v5/model.safetensors --seed 6 --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.75 --texture-bank /work/textures --camera-effects --static-probability 0.15 \
    --consistency-weight 2.0 --consistency-noise 0.5
