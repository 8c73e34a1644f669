# 23) session 16: run 22's state (kept in the machine-local runs/ folder) did not survive the session, so this
#     starts again from the shipped weights: run 21's recipe (iterated own-output contexts) at half the peak
#     learning rate, so that the step steadies while staying nearer the shipped accuracy; a fresh pool (seed 23).
#     Run from /work (the checkout is /work/main); meant to finish within the session, as runs/ does not outlive it
recsm-train --preset lite --k 3 --steps 2000 --batch-size 4 --crop 144 320 --init-from main/artifacts/recsm-lite.safetensors \
    --seed 23 --pool-clips 240 --eval-every 400 --checkpoint-every 50 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 5e-5 --occluded-weight 1.0 \
    --context-iterations 8 --out runs/lite-v23
