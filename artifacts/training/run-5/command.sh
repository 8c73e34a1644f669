# run 5: the DOM image-only blocks once per frame (dom_image_blocks=4); DOM fresh, MREMs continue (3524 s)
recsm-train --preset lite --k 3 --steps 3400 --batch-size 4 --crop 144 320 --out /work/runs/lite-v5 \
    --init-from /work/runs/lite-v4/model.safetensors --reinitialise dom --train-only dom --train-only mrems \
    --seed 4 --pool-clips 160 --eval-every 500 --checkpoint-every 100 --threads 2
