# run 7 (not shipped): 700 steps from run 6. Recorded at the time: the three options below changed from run 6;
# the others as run 6 (this file was written later, from artifacts/README.md)
recsm-train --preset lite --k 3 --steps 700 --init-from /work/runs/lite-v6/model.safetensors \
    --consistency-weight 10 --consistency-noise 0.05 --static-probability 0.3
