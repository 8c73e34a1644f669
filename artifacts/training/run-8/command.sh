# run 8 (not shipped): the settle term; stopped at step 2186 of 2800, resumed once (--resume) at step 200
recsm-train --preset lite --k 3 --steps 2800 --batch-size 4 --crop 144 320 --init-from /work/runs/run6.safetensors --seed 8 \
    --pool-clips 240 --eval-every 700 --checkpoint-every 100 --threads 2 --flying-fraction 0.6 \
    --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects --static-probability 0.2 \
    --settle-weight 1.0 --consistency-weight 2.0 --consistency-noise 0.5 --out /work/runs/run8
