# run 10 (not shipped): 1800 steps from the shipped weights (coarse state), sequences of 4 frames, a gentler
# learning rate (plateau 1e-4), a stronger contraction term on smaller noise (weight 4, +-0.25 px), 25 % still
# sequences; 5034 s on this 2-core CPU machine (tests were running beside it part of the time)
recsm-train --preset lite --k 3 --steps 1800 --batch-size 4 --crop 144 320 --init-from artifacts/recsm-lite.safetensors \
    --seed 10 --sequence-length 4 --pool-clips 240 --eval-every 600 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.6 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --out /work/runs/run10
# evaluated with: recsm-eval --checkpoint /work/runs/run10/model.safetensors --out eval-report.json --threads 2 (68 s)
