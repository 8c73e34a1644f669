# run 12: only the third SCS's MREM (mrems.2) trained, from run 11's weights, with a stronger contraction term and
# more still sequences: run 11's instability lives in SCS 3 (still-frame p99 |d10-d9| on Aloe K=1/2/3: 3.8/7.3/23.9 px)
recsm-train --preset lite --k 3 --steps 1400 --batch-size 4 --crop 144 320 --init-from /work/runs/run11/model.safetensors \
    --train-only mrems.2 --seed 12 --pool-clips 240 --eval-every 700 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.8 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.3 --consistency-weight 8.0 --consistency-noise 0.25 --peak-lr 1e-4 --out /work/runs/run12
# 1101 s on this 2-core CPU machine (0.8 s/step: only mrems.2 trained)
# evaluated with: recsm-eval --checkpoint /work/runs/run12/model.safetensors --out eval-report.json --threads 2 (71 s)
