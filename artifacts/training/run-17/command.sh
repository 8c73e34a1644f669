# run 17: the control for run 16: the same command (same seed, so the same clip pool and batches) in the lite
# preset, without dom_image_detail. Only the DOM and the MREMs trained from run 13's weights.
recsm-train --preset lite --k 3 --steps 1500 --batch-size 4 --crop 144 320 --init-from /work/runs/run13/model.safetensors \
    --train-only dom --train-only mrems \
    --seed 16 --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --out /work/runs/run17
# 1884 s on this 2-core CPU machine (1.26 s/step: backbone and keyframe head frozen); not shipped
# evaluated with: recsm-eval --checkpoint /work/runs/run17/model.safetensors --out eval-report.json --threads 2
