# 27) session 20: the reseed gate (recsm/reseed.py, preset lite-reseed): every step also runs the keyframe head's
#     full-range search at 1/16, and a gate per 1/16 pixel moves SCS 1's coarsest estimate towards it where the
#     previous state matches worse. Only the gate is trained (--train-only mrems.0.reseed): every other weight and
#     batch-norm statistic stays the shipped file's, so the run says what the gate alone does. Run 26's pool
#     (seed 26, its clip cache linked), run 24's recipe otherwise, at a learning rate for new weights. 800 steps,
#     1492 s (1.9 s/step: only the gate's parameters take gradients). The code is at commit d1f64a0; the commit
#     after it removed it again (artifacts/README.md, "Not shipped: run 27").
recsm-train --preset lite-reseed --k 3 --steps 800 --batch-size 4 --crop 144 320 --init-from main/artifacts/recsm-lite.safetensors \
    --train-only mrems.0.reseed --seed 26 --pool-clips 240 --eval-every 400 --checkpoint-every 50 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 3e-4 --occluded-weight 1.0 \
    --out runs/lite-v27
