# run 3: the current lite architecture (DOM at 1/4 + convex upsampling, correlation looked up per SCS);
# every tensor of run 2 loads (only dom.upsampler.mask is new), 160 new clips (seed 2), 3200 steps (6001 s)
recsm-train --preset lite --k 3 --steps 3200 --batch-size 4 --crop 144 320 --out /work/runs/lite-v3 \
    --init-from /work/runs/lite-v2/model.safetensors --seed 2 --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2
