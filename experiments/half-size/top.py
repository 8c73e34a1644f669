import json, sys, collections
from pathlib import Path
import onnxruntime as ort, numpy as np
p = sys.argv[1]
so = ort.SessionOptions(); so.enable_profiling = True; so.profile_file_prefix = "/work/runs/prof2/p"
so.intra_op_num_threads = 2
s = ort.InferenceSession(p, so, providers=["CPUExecutionProvider"])
rng = np.random.default_rng(0)
feeds = {i.name: (rng.uniform(0, 255, i.shape) if i.name != "prev_disp" else rng.uniform(0, 60, i.shape)).astype(np.float32) for i in s.get_inputs()}
for _ in range(4): s.run(None, feeds)
ev = [e for e in json.load(open(s.end_profiling())) if e.get("cat") == "Node" and e["name"].endswith("_kernel_time")]
ev = ev[len(ev)//4:]
tot = collections.Counter(); shapes = {}
for e in ev:
    n = e["name"][:-len("_kernel_time")]
    tot[(n, e["args"].get("op_name"))] += e["dur"]
    shapes[n] = e["args"].get("output_type_shape")
T = sum(tot.values())
for (n, op), us in tot.most_common(int(sys.argv[2]) if len(sys.argv) > 2 else 40):
    if "/" in n.strip("/") and not n.startswith("/"): pass
    print(f"{us/3/1e3:7.2f} ms {100*us/T:5.1f}%  {op:18s} {n[:70]}  {str(shapes[n])[:60]}")
print("total", T/3/1e3)
