# run 11: 3600 steps continuing run 10's weights (coarse state): mostly flying-objects clips (80 %),
# plateau learning rate 2e-4, contraction term weight 4 on +-0.25 px, 20 % still sequences, 3 frames per sample
recsm-train --preset lite --k 3 --steps 3600 --batch-size 4 --crop 144 320 --init-from /work/runs/run10/model.safetensors \
    --seed 11 --pool-clips 240 --eval-every 600 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.8 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.2 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 2e-4 --out /work/runs/run11

# stopped at step 300 (the machine was shared) and resumed with a 2400-step schedule:
recsm-train --preset lite --k 3 --steps 2400 --batch-size 4 --crop 144 320 --resume \
    --seed 11 --pool-clips 240 --eval-every 600 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.8 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.2 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 2e-4 --out /work/runs/run11
# paused (SIGSTOP) for about 10 minutes near step 1300 while the precision-variant export ran; the log says 5801 s since the
# resume, the pause and the time shared with exports, evaluations and tests included (about 1.6 s/step when alone)
# evaluated with: recsm-eval --checkpoint /work/runs/run11/model.safetensors --out eval-report.json --threads 2 (86 s)
