# Run in session 11 with --preset lite while that preset had dom_image_detail; that preset is now called lite-detail.
# run 16: run 13's weights in the lite preset with dom_image_detail, only the DOM (with its new detail inputs) and
# the MREMs trained; the backbone and the keyframe head stay run 13's exactly (run 15 trained everything and its
# keyframe estimate degraded on large-disparity clips). Run 13's recipe otherwise, fresh pool seed 16, 1500 steps.
recsm-train --preset lite-detail --k 3 --steps 1500 --batch-size 4 --crop 144 320 --init-from /work/runs/run13/model.safetensors \
    --train-only dom --train-only mrems \
    --seed 16 --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --out /work/runs/run16
# 1899 s on this 2-core CPU machine (1.27 s/step: backbone and keyframe head frozen); not shipped
# evaluated with: recsm-eval --checkpoint /work/runs/run16/model.safetensors --out eval-report.json --threads 2
