#!/bin/bash
# Waits for run 35's trainer to exit, then judges it if it reached step 4800.
while pgrep -f 'recsm-train --preset cpu' > /dev/null; do sleep 20; done
tail -2 /work/runs/cpu-35.log
last=$(tail -1 /work/runs/cpu-35/train_log.jsonl | python3 -c "import json,sys; print(json.load(sys.stdin)['step'])")
echo "last step $last"
[ "$last" -ge 4799 ] && bash /work/runs/cpu35-judge.sh
echo done
