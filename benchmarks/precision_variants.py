"""The precision variants of an exported bundle, for benchmarks/run.py: a timer per validated
(provider, precision) session of its K=3 graph, and recsm-run end to end on the sample clip per variant.

The bundle is one `recsm-export --precision fp32,bf16,int8,fp16` wrote: its manifest lists the
sessions that passed validation and the accuracy gate (with their gate figures) and, under
"variants", the refused ones with why.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from recsm_export.export.graphs import step_spec
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs
from recsm_export.runtime.providers import SessionSettings, short_name, status
from recsm_export.runtime.sessions import create_session
from recsm_export.runtime.runner import StreamRunner, load_manifest
from recsm_export.stream.job import RunOptions, run_stream
from recsm_export.stream.source_spec import SourceSpec, open_source


def variant_key(entry: dict) -> str:
    return f"variant {short_name(entry['provider'])} {entry['precision']}"


def variant_timers(bundle: Path, threads: int, k: int = 3) -> tuple[dict, list[dict], list[dict]]:
    """(timer name -> callable running the K graph once, the listed sessions usable here, the refused candidates)."""
    manifest = load_manifest(bundle)
    graph = manifest.graphs[step_spec(k).name]
    height, width = graph.inputs[0].shape[2:]
    feeds = as_feeds(step_spec(k), example_inputs(step_spec(k), height, width, seed=1))
    timers, rows = {}, []
    for entry in manifest.sessions:
        if not status(entry.provider).available:
            continue
        path = bundle / entry.files.get(step_spec(k).name, graph.file)
        session = create_session(path, SessionSettings(entry.provider, entry.hint, threads))
        key = variant_key({"provider": entry.provider, "precision": entry.precision})
        timers[key] = lambda session=session: session.run(None, feeds)
        accuracy = entry.accuracy.get(path.name, {})
        rows.append({"key": key, "provider": entry.provider, "precision": entry.precision, "file": path.name,
                     "gate_synthetic_d1_percent": accuracy.get("synthetic_d1_percent"), "gate_aloe_d1_percent": accuracy.get("aloe_d1_percent")})
    refused = [row for row in manifest.variants["candidates"] if not row["accepted"]]
    return timers, rows, refused


def end_to_end(bundle: Path, video: Path, gt: Path | None, threads: int, sessions: list[dict]) -> list[dict]:
    """recsm-run (run_stream, PNGs written) on `video` for every variant: frames/s and D1 against `gt`."""
    out = []
    for entry in sessions:
        runner = StreamRunner.open(bundle, providers=[entry["provider"]], precision=entry["precision"], threads=threads)
        with tempfile.TemporaryDirectory() as tmp:
            result = run_stream(runner, open_source(SourceSpec(video=str(video))), RunOptions(out=Path(tmp) / "run", gt_dir=gt))
        row = {"key": entry["key"], "fps": result.fps, "frames": result.frames}
        if result.metrics:
            row["d1_percent"] = 100 * result.metrics["mean"]["d1"]
            row["epe"] = result.metrics["mean"]["epe"]
        out.append(row)
    return out
