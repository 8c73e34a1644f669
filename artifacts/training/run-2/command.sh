# run 2: fine-tune of run 1 on 160 new clips (seed 1), fresh 800-step schedule, stopped at its step 735 (~2060 s)
recsm-train --preset lite --k 3 --steps 800 --batch-size 4 --crop 144 320 --out /work/runs/lite-v2 \
    --init-from /work/runs/lite-v1/model.safetensors --seed 1 --pool-clips 160 --eval-every 400 --checkpoint-every 100 --threads 2
