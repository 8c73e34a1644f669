"""Scratch (issue 37): the K=3 step on the half-size frame, its outputs upsampled x2, against the full-size step and
StereoSGBM at 384x1248, in the same rounds. Random weights (times do not depend on them)."""
import sys, time, tempfile, collections, os, signal, subprocess
from pathlib import Path
import numpy as np, cv2, torch
import torch.nn.functional as F
from recsm import RecSM, RecSMConfig
from recsm.model.network import StepResult
from recsm.model.resample import upsample_disparity, downsample_disparity
from recsm_export.export.graphs import step_spec
from recsm_export.export.pipeline import export_unvalidated
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs
from recsm_export.runtime.providers import SessionSettings, create_session
from recsm.evaluation.baselines import sgbm_disparity, sgbm_matcher

class HalfSize(RecSM):
    def step(self, left, right, prev_disp=None, k=None, tiled_correlation=True):
        small = lambda x: F.avg_pool2d(x, 2)
        r = super().step(small(left), small(right), None if prev_disp is None else downsample_disparity(prev_disp, 2), k, tiled_correlation)
        return StepResult(upsample_disparity(r.state, 2), upsample_disparity(r.shown, 2))

H, W = 384, 1248
tmp = Path(tempfile.mkdtemp())
sessions = {}
for name, cls, preset, k in [("lite_k3", RecSM, "lite", 3), ("lite_half_k3", HalfSize, "lite", 3), ("cpu_k3", RecSM, "cpu", 3),
                             ("cpu_half_k3", HalfSize, "cpu", 3), ("lite_half_k1", HalfSize, "lite", 1)]:
    torch.manual_seed(0)
    model = cls(RecSMConfig.preset(preset)).eval()
    spec = step_spec(k)
    path = tmp / f"{name}.onnx"
    export_unvalidated(model, spec, path, H, W)
    sessions[name] = (create_session(path, SessionSettings(threads=2)), as_feeds(spec, example_inputs(spec, H, W, seed=1)))
    print("exported", name, flush=True)
trainer = subprocess.run(["pgrep", "-f", "recsm-train --preset cpu"], capture_output=True, text=True).stdout.split()
for p in trainer: os.kill(int(p), signal.SIGSTOP)
try:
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
finally:
    for p in trainer: os.kill(int(p), signal.SIGCONT)
for name in timers:
    ratio = np.array(times["sgbm"]) / np.array(times[name])
    print(f"{name:16s} {np.median(times[name])*1e3:7.1f} ms   sgbm/this {np.median(ratio):.2f} ({ratio.min():.2f}-{ratio.max():.2f})")
for a, b in (("lite_k3", "lite_half_k3"), ("cpu_k3", "cpu_half_k3")):
    v = np.array(times[a]) / np.array(times[b]); print(f"{a}/{b} {np.median(v):.2f} ({v.min():.2f}-{v.max():.2f})")
