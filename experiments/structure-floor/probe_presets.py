"""Scratch (issue 37, session 30): how fast can a network of RecSM's structure step at 384x1248 on this CPU? Each preset's
K=3 step (random weights: times do not depend on them), ONNX Runtime CPU fp32, 2 threads, StereoSGBM in the same rounds."""
import collections, tempfile, time
from pathlib import Path
import cv2, numpy as np, torch
from recsm import RecSM, RecSMConfig
from recsm_export.export.graphs import step_spec
from recsm_export.export.pipeline import export_unvalidated
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs
from recsm_export.runtime.providers import SessionSettings, create_session
from recsm.evaluation.baselines import sgbm_disparity, sgbm_matcher

H, W = 384, 1248
tmp = Path(tempfile.mkdtemp())
sessions = {}
variants = [("lite", {}), ("cpu", {}), ("tiny", {}), ("tiny_no_guidance", {"upsample_guidance": 0.0}),
            ("tiny_bilinear", {"upsample_guidance": 0.0, "dom_upsample": "bilinear"})]
for name, overrides in variants:
    torch.manual_seed(0)
    preset = name.split("_")[0]
    model = RecSM(RecSMConfig.preset(preset, **overrides)).eval()
    spec = step_spec(3)
    path = tmp / f"{name}.onnx"
    export_unvalidated(model, spec, path, H, W)
    sessions[name] = (create_session(path, SessionSettings(threads=2)), as_feeds(spec, example_inputs(spec, H, W, seed=1)))
    print("exported", name, sum(p.numel() for p in model.parameters()), "parameters", flush=True)
cv2.setNumThreads(2)
rng = np.random.default_rng(0)
left = (rng.random((H, W, 3)) * 255).astype(np.uint8)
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
    print(f"{name:18s} {np.median(times[name])*1e3:7.1f} ms   sgbm/this {np.median(ratio):.2f} ({ratio.min():.2f}-{ratio.max():.2f})")
