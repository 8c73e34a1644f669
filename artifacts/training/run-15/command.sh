# Run in session 11 with --preset lite while that preset had dom_image_detail; that preset is now called lite-detail.
# run 15: run 13's weights and recipe in the lite preset with dom_image_detail (the DOM's image-only blocks and
# the convex upsampler also read the full-resolution left image, space-to-depth at 1/4; both start at zero, so
# step 0 is run 13 exactly), fresh pool seed 15, 2000 steps.
recsm-train --preset lite-detail --k 3 --steps 2000 --batch-size 4 --crop 144 320 --init-from /work/runs/run13/model.safetensors \
    --seed 15 --pool-clips 240 --eval-every 500 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --out /work/runs/run15
# 3635 s on this 2-core CPU machine (1.8 s/step; tests and probes ran beside it part of the time); not shipped
# evaluated with: recsm-eval --checkpoint /work/runs/run15/model.safetensors --out eval-report.json --threads 2 (83 s)
