"""Scratch (issue 37): the K=3 step at 384x1248 with the Lite0 trunk on the full-size image (taps 2, 4, 5: 24 channels
at 1/4, 40 at 1/8, 80 at 1/16) against the cpu preset (half-size image) and lite, StereoSGBM in the same rounds.
Random weights (times do not depend on them); ORT CPU fp32, 2 threads."""
import time, tempfile, collections, dataclasses
from pathlib import Path
import numpy as np, cv2, torch
from recsm import RecSM, RecSMConfig
from recsm.model.config import BackboneConfig
from recsm_export.export.graphs import step_spec
from recsm_export.export.pipeline import export_unvalidated
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs
from recsm_export.runtime.providers import SessionSettings, create_session
from recsm.evaluation.baselines import sgbm_disparity, sgbm_matcher
H, W = 384, 1248
cpu = RecSMConfig.preset("cpu")
full = dataclasses.replace(cpu, backbone=BackboneConfig(trunk="lite0", lite0_input_scale=1, lite0_taps=(2, 4, 5)))
tmp = Path(tempfile.mkdtemp()); sessions = {}
for name, cfg in [("lite_k3", RecSMConfig.preset("lite")), ("cpu_k3", cpu), ("cpu_full_k3", full)]:
    torch.manual_seed(0); model = RecSM(cfg).eval(); spec = step_spec(3); path = tmp / f"{name}.onnx"
    export_unvalidated(model, spec, path, H, W)
    sessions[name] = (create_session(path, SessionSettings(threads=2)), as_feeds(spec, example_inputs(spec, H, W, seed=1)))
    print("exported", name, sum(p.numel() for p in model.parameters()), "parameters", flush=True)
cv2.setNumThreads(2)
left = (np.random.default_rng(0).random((H, W, 3)) * 255).astype(np.uint8)
matcher = sgbm_matcher(128)
timers = {"sgbm": lambda: sgbm_disparity(matcher, left, left)}
for name, (s, f) in sessions.items():
    timers[name] = (lambda s=s, f=f: s.run(None, f))
times = collections.defaultdict(list)
for r in range(7):
    for name, fn in timers.items():
        fn(); ts = []
        for _ in range(5):
            t = time.perf_counter(); fn(); ts.append(time.perf_counter() - t)
        times[name].append(float(np.median(ts)))
for name in timers:
    ratio = np.array(times["sgbm"]) / np.array(times[name])
    print(f"{name:14s} {np.median(times[name])*1e3:7.1f} ms   sgbm/this {np.median(ratio):.2f} ({ratio.min():.2f}-{ratio.max():.2f})")
for a, b in (("lite_k3", "cpu_full_k3"), ("lite_k3", "cpu_k3")):
    v = np.array(times[a]) / np.array(times[b]); print(f"{a}/{b} {np.median(v):.3f} ({v.min():.3f}-{v.max():.3f})")
