#!/bin/bash
# Run 35's judging (docs/experiments.md, "Run 35"), in the rule's order: the dev comparison, recsm-eval (generated
# K=3 <= 2 % is a clause; the rest is reported), then both exports at 384x1248 (closed loop) and one compare_steps run.
cd /work/main && . .venv/bin/activate
R=/work/runs/cpu-35
recsm-compare artifacts/recsm-lite.safetensors $R/model.safetensors --texture-bank /work/runs/textures --threads 2 \
    --reuse /work/runs/half-32/compare-final.json --out $R/compare.json > $R/compare.log 2>&1; echo "compare rc $?"
passed=$(python -c "
import json; c = json.load(open('$R/compare.json'))['checkpoints'][1]
print(int(all(c[s]['mean'] <= 2 * c[s]['standard_error'] for s in ('flying_vs_first', 'road_vs_first'))))")
echo "dev clause passed: $passed"
recsm-eval --checkpoint $R/model.safetensors --out $R/eval/eval-report.json --threads 2 > $R/eval.log 2>&1; echo "eval rc $?"
[ "$passed" = 1 ] || exit 0
recsm-export --checkpoint $R/model.safetensors --k 1,3 --opset 17 --threads 2 --precision fp32 --skip-profile --out $R/bundle > $R/export.log 2>&1; echo "export rc $?"
recsm-export --checkpoint artifacts/recsm-lite.safetensors --k 1,3 --opset 17 --threads 2 --precision fp32 --skip-profile --out $R/bundle-lite > $R/export-lite.log 2>&1; echo "lite export rc $?"
python benchmarks/compare_steps.py $R/bundle-lite $R/bundle --k 1,3 --rounds 7 --runs 5 --threads 2 > $R/compare-steps.log 2>&1; echo "compare_steps rc $?"
