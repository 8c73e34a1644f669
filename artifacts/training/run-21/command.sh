# 21) run 13's recipe from the shipped weights (photometric term on the shown output), plus iterated own-output
#     contexts (--context-iterations 8, new in session 15): the second frame's context is the keyframe output run
#     0..8 more steps on the first frame without gradient; a fresh pool (seed 21)
recsm-train --preset lite --k 3 --steps 2200 --batch-size 4 --crop 144 320 --init-from artifacts/recsm-lite.safetensors \
    --seed 21 --pool-clips 240 --eval-every 400 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --context-iterations 8 --out runs/lite-v21
