#!/usr/bin/env bash
# The GPU rows, prepared for the session that is lent a GPU: one call, then commit $OUT's tables.
#
#   bash benchmarks/gpu_check.sh [OUT]        (default OUT: artifacts/gpu)
#
# On a machine with CUDA / TensorRT: exports the shipped checkpoint at 384x1248 with K=1,3 on cuda, tensorrt and
# cpu in fp32 and fp16 (each variant validated against torch and gated on accuracy, confidence included), which
# profiles K1/K3 per provider beside the CPU; then recsm-run against the bare session loop on the GPU (the state
# stays on the device between steps). Writes OUT/gpu-check.md. Without a GPU provider it says in one line per
# provider why it is absent and exits 0 (tests/test_gpu_check.py runs it so).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-artifacts/gpu}

usable=$(python - <<'PY'
from recsm_export.runtime import providers
usable = []
for name in ("CUDAExecutionProvider", "TensorrtExecutionProvider"):
    state = providers.status(name)
    if state.available:
        usable.append(providers.spec(name).aliases[0])
    else:
        print(f"{providers.short_name(name)}: absent: {state.reason}", flush=True)
print("GPUS=" + ",".join(usable))
PY
)
echo "$usable" | grep -v '^GPUS='
gpus=$(echo "$usable" | grep '^GPUS=' | cut -d= -f2)
if [ -z "$gpus" ]; then
    echo "no GPU provider here: nothing to measure"
    exit 0
fi

mkdir -p "$OUT"
recsm-export --k 1,3 --opset 17 --providers "$gpus,cpu" --precision fp32,fp16 --out "$OUT/bundle" | tee "$OUT/export.txt"
first=$(echo "$gpus" | cut -d, -f1)
python benchmarks/stream_throughput.py "$OUT/bundle" --provider "$first" --pairs 3 --memory-frames 200 \
    --json "$OUT/stream-throughput.json" | tee "$OUT/stream-throughput.md"
python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
manifest = json.loads((out / "bundle" / "manifest.json").read_text())
lines = ["# GPU check: the shipped checkpoint at 384x1248", "", "| graph | provider | precision | median ms | fps |", "|---|---|---|---:|---:|"]
for g in manifest["profile"]["graphs"]:
    lines.append(f"| {g['file']} | {g['provider']} | {g['precision']} | {g['median_ms']} | {g['fps']} |")
lines += ["", "Sessions the runner may use (fastest first), with the accuracy gate's figures:", ""]
lines += [f"- {s['provider']} {s['precision']} ({s.get('runtime', '')}): step {s['step_median_ms']} ms, {s['accuracy']}"
          for s in manifest["sessions"]]
lines += ["", "recsm-run against the bare loop: stream-throughput.md beside this file."]
(out / "gpu-check.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))
PY
