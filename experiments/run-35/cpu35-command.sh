# Run 35 (session 29, docs/experiments.md). Resume: bash runs/cpu35-command.sh --resume   (drops --init-from/--reinitialise)
cd /work && . main/.venv/bin/activate
if [ "${1:-}" = "--resume" ]; then start="--resume"; else start="--init-from main/artifacts/recsm-lite.safetensors --reinitialise features"; fi
exec recsm-train --preset cpu $start --k 3 --steps 4800 --batch-size 4 --crop 144 320 --seed 35 --pool-clips 240 \
    --eval-every 300 --checkpoint-every 10 --threads 2 --flying-fraction 0.7 --road-photo-fraction 0.5 \
    --texture-bank runs/textures --camera-effects --static-probability 0.25 --consistency-weight 4.0 \
    --consistency-noise 0.25 --peak-lr 2e-4 --occluded-weight 1.0 --out runs/cpu-35
