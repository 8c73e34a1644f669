# run 4: SCS 2 and 3 at half width; their MREMs start fresh and are the only modules trained (3140 s)
recsm-train --preset lite --k 3 --steps 3600 --batch-size 4 --crop 144 320 --out /work/runs/lite-v4 \
    --init-from /work/runs/lite-v3/model.safetensors --reinitialise mrems.1 --reinitialise mrems.2 \
    --train-only mrems.1 --train-only mrems.2 --seed 3 --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2
