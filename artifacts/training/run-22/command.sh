# 22) continues run 21 (iterated own-output contexts) on a fresh pool (seed 22) with a longer schedule, meant to
#     span two sessions: started in session 15, resumed with --resume (same command plus --resume, without --init-from)
recsm-train --preset lite --k 3 --steps 4000 --batch-size 4 --crop 144 320 --init-from runs/lite-v21/model.safetensors \
    --seed 22 --pool-clips 240 --eval-every 400 --checkpoint-every 50 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --context-iterations 8 --out runs/lite-v22
