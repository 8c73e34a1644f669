"""Stage 5: the deployable bundle directory (DESIGN section 3), written atomically.

Everything is written into a temporary sibling directory; only a complete, validated bundle is
renamed into place. An existing bundle at the destination is left untouched by a failed export
and replaced as a whole by a successful one. Verification lives in runtime/manifest.py (load_manifest),
so the standalone runner.py and the toolkit verify bundles with the same code.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from recsm_export.files.json_text import json_text
from recsm_export.files import staging as _staging
from recsm_export.files.staging import NotOursError, recover_leftovers, staging_directory  # noqa: F401  (the export's staging)
import importlib

from recsm_export.runtime import runner
from recsm_export.runtime.manifest import MANIFEST, Manifest, load_manifest, sha256_file

WHAT = "a RecSM bundle (no manifest.json)"
# What a bundle carries of the runtime (recsm_export/runtime/): its file in the bundle -> the module copied there.
RUNTIME_FILES = {"runner.py": runner, **{f"recsm_{name}.py": importlib.import_module(f"recsm_export.runtime.{name}")
                                         for name in runner.BUNDLED_MODULES}}


def is_bundle(folder: Path) -> bool:
    """A previous export's bundle: the only kind of directory an export may replace."""
    return (Path(folder) / MANIFEST).is_file()


def check_destination(destination: Path) -> None:
    """Refuse early (before minutes of export) a destination that is not ours to replace."""
    _staging.check_replaceable(destination, is_bundle, WHAT)


def commit(staging: Path, destination: Path) -> Path:
    return _staging.commit(staging, destination, is_bundle, WHAT)


def load(path: str | os.PathLike) -> Manifest:
    """Verify a bundle (schema, presence, sizes, sha256, paths inside it) and return its manifest."""
    return load_manifest(path)


def write_runner(staging: Path) -> list[str]:
    """Verbatim copies of the runtime's modules (numpy + onnxruntime only). Returns their names."""
    for name, module in RUNTIME_FILES.items():
        shutil.copyfile(module.__file__, staging / name)
    return list(RUNTIME_FILES)


def file_table(staging: Path, names: list[str]) -> dict:
    return {name: {"sha256": sha256_file(staging / name), "bytes": (staging / name).stat().st_size} for name in sorted(names)}


def write_json(path: Path, data) -> None:
    path.write_text(json_text(data, default=str, indent=1) + "\n")


def budget_section(budget: dict) -> str:
    """How `--budget-ms` chose this bundle: the candidates' measured steps and dev-clip D1, the choice."""
    def row(c) -> str:
        d1 = "-" if c["dev_d1_percent"] is None else f"{c['dev_d1_percent']:.2f}"
        return f"| {c['height']}x{c['width']} | {c['k']} | {c['step_ms']:.1f} ({c['provider'].replace('ExecutionProvider', '')}) | {d1} |"
    chosen, (h, w) = budget["chosen"], budget["frame_size"]
    rows = "\n".join(row(c) for c in budget["candidates"])
    against = budget.get("relative_to_sgbm")
    relative = f" ({against['factor']:g} x StereoSGBM's {against['sgbm_ms']:.1f} ms in the same rounds)" if against else ""
    return f"""
## Chosen by a frame budget

`recsm-export --budget-ms {budget['budget_ms']:g}`{relative} for {h}x{w} frames chose {chosen['height']}x{chosen['width']} K={chosen['k']}:
a step of {chosen['step_ms']:.1f} ms on the export machine (frames scaled into the graph and the disparity back, as the
runner does), the lowest D1 on the {budget['dev_clips']['clips']} generated dev clips among the candidates within the
budget. recsm-run warns once when its live rate falls below the rate this step gives.

| graph | K | step ms (provider) | dev D1 % |
|---|---:|---:|---:|
{rows}
"""


def bundle_readme(manifest: Manifest) -> str:
    def what(graph) -> str:
        outputs = ", ".join(p.name for p in graph.outputs)
        if graph.is_keyframe:
            return f"keyframe: (left, right) -> {outputs}"
        return "step K=%d: (left, right, prev_disp) -> %s" % (graph.k, outputs)

    graphs = "\n".join(f"| `{g.file}` | {what(g)} | {g.nodes_after} |" for g in manifest.graphs.values())
    inp = manifest.input
    size = "dynamic (multiple of %d)" % inp.padding_multiple if inp.dynamic else f"{inp.height}x{inp.width}"
    trained = manifest.model["weights"]

    def session_row(entry) -> str:
        ms = entry.step_median_ms
        step_files = ", ".join(f"`{f}`" for name, f in sorted(entry.files.items()) if not manifest.graphs[name].is_keyframe)
        return f"| {entry.provider} | {entry.precision} | {step_files or '-'} | {'-' if ms is None else f'{ms:.1f}'} |"

    sessions = "\n".join(session_row(e) for e in manifest.sessions)
    refused = [c for c in manifest.variants.get("candidates", []) if not c["accepted"]]
    state_text = ("\nThe graphs also output `state`, the recursion's own disparity: feed it, not `disp`, back as the next "
                  "step's `prev_disp`\n(the runner does). `disp` is what to show: the same estimate with a photometric "
                  "term that settles each\ndepth edge by the right view, kept out of the recursion because there it "
                  "would amplify noise.") if manifest.separate_state else ""
    confidence_text = ("\nThe last output, `confidence`, is the probability in 0..1 that `disp` at each pixel is within KITTI's "
                       "rule\n(error <= 3 px or <= 5 %): keep the pixels above a threshold, mark the others invalid "
                       "(`runner.confidence`).") if manifest.has_confidence else ""
    refused_text = "".join(f"\n- refused: {c['provider']} ({c['precision']}): {c['refused_because']}" for c in refused)
    budget_text = budget_section(manifest.budget) if manifest.budget else ""
    return f"""# RecSM bundle

Recursive video stereo matching (RecSM), exported by recsm-deploy {manifest.provenance['versions'].get('recsm-deploy')}.
Weights: {trained}. Opset {manifest.opset}. Input size: {size}.

| graph | what | nodes |
|---|---|---|
{graphs}

Inputs: RGB (not BGR), float32 in 0..255, NCHW, rectified; normalisation happens inside the graphs.
Output: left-view disparity in pixels.{state_text}{confidence_text}
{budget_text}
## Run it (numpy + onnxruntime only)

```python
from runner import StreamRunner          # this folder's runner.py, a copy of recsm_export/runtime/runner.py
runner = StreamRunner.open(".")          # verifies every file's sha256 first
disp = runner.step(left_rgb, right_rgb)  # HxWx3 uint8 -> HxW float32 pixels; state is kept inside
trust = runner.confidence                # HxW float32 in 0..1 (None for bundles without one)
runner.reset()                           # e.g. after a scene cut; the next frame runs init.onnx

from recsm_depth import depth_from_disparity, point_cloud   # metres and point clouds, numpy only
depth_m = depth_from_disparity(disp, fx, baseline)          # fx: rectified px; baseline: metres; 0 = invalid
```

`runner.py` needs the `recsm_*.py` files beside it: the runtime's other modules (`recsm_providers.py` the\nexecution providers it may use, `recsm_manifest.py` the manifest's reader; `docs/bundle-format.md` in recsm-deploy\ndocuments every field).

## Sessions the runner picks from (fastest first; `StreamRunner.open(".", precision="int8")` names one)

| provider | precision | step graphs | largest step ms |
|---|---|---|---|
{sessions}
{refused_text}

`validation.json` holds the torch-vs-ONNX Runtime comparison (open and closed loop), `profile.json`
the timings per provider, `manifest.json` what to load, how to preprocess and where it came from.
"""
