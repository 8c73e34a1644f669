# run 13: from run 10's weights (coarse state), occluded pixels supervised (weight 1: the left border's band and the
# left-only pixels beside objects, which real ground truth scores), run 10's gentle plateau and contraction term
recsm-train --preset lite --k 3 --steps 3000 --batch-size 4 --crop 144 320 --init-from /work/runs/run10/model.safetensors \
    --seed 13 --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --out /work/runs/run13
# 5082 s on this 2-core CPU machine (1.6 s/step alone; short probes ran beside it); shipped
# evaluated with: recsm-eval --checkpoint /work/runs/run13/model.safetensors --out eval-report.json --threads 2 (67 s)
