# run 20: the shipped weights (run 13 + colour guidance) with the photometric term on the shown output only (the
# display/state split); only the convex upsampler's learned weight logits train, supervised on the state and the
# shown output alike, so they learn to work with the term while the rest of the recursion stays as shipped.
# --init-from: the file shipped before session 14 (run 13's weights + the colour guidance, sha256 d81db4971a17dc10...).
recsm-train --preset lite --upsample-photometric 32 --k 3 --steps 800 --batch-size 4 --crop 144 320 \
    --init-from artifacts/recsm-lite.safetensors --train-only dom.upsampler \
    --seed 20 --pool-clips 240 --eval-every 400 --checkpoint-every 100 --threads 2 \
    --flying-fraction 0.7 --road-photo-fraction 0.5 --texture-bank /work/textures --camera-effects \
    --static-probability 0.25 --consistency-weight 4.0 --consistency-noise 0.25 --peak-lr 1e-4 --occluded-weight 1.0 \
    --out /work/runs/run20
# Session 14: 1321 s on this 2-core CPU machine (1.1 s/step with a test run beside it for most of it).
# Not shipped. Decision data (held-out dev seeds, /work/runs/probe20/compare.py): flying dev D1 28.23 % (the shipped
# weights with the term on the shown output: 28.26), road dev 0.72 % (0.73), seed +-0.01 px p99 at frame 30 on three
# dev clips 0.00/0.124/0.00 px (0.00/0.041/0.00): no accuracy gained, and the state (which shares the upsampler) moved.
# (Both measured with the right view sampled at the nearest column, as match_costs then did.)
