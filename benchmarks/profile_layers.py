"""Where the time goes: ONNX Runtime's profiler on one exported graph, grouped by module.

    python benchmarks/profile_layers.py [--checkpoint C] [--k 3] [--size 384 1248] [--runs 5] [--depth 3]

Exports the step graph for K (or the keyframe graph with --k 0), runs it with
SessionOptions.enable_profiling, and sums each node's kernel time by the first `depth` parts of
its torch module path (the exporter names nodes "/model/mrems.0/..."), and by op type;
--within keeps only one module's nodes. Prints both tables as markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import torch

from recsm import RecSM, RecSMConfig, load_checkpoint
from recsm.model.checkpoint import SHIPPED_CHECKPOINT
from recsm_export.export.graphs import KEYFRAME_SPEC, step_spec
from recsm_export.export.pipeline import export_unvalidated
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs
from recsm_export.runtime.providers import SessionSettings
from recsm_export.runtime.sessions import create_session


def module_of(node_name: str, depth: int) -> str:
    parts = [p for p in node_name.split("/") if p]
    return "/".join(parts[:-1][:depth]) or "(top level)"


def profile(path: Path, feeds: dict, runs: int, threads: int) -> list[dict]:
    session = create_session(path, SessionSettings(threads=threads, profile_prefix=str(path.with_suffix(""))))
    session.run(None, feeds)  # warm-up, excluded below
    for _ in range(runs):
        session.run(None, feeds)
    events = json.loads(Path(session.end_profiling()).read_text())
    node_events = [e for e in events if e.get("cat") == "Node" and e["name"].endswith("_kernel_time")]
    # Drop the warm-up run: the first len/(runs+1) kernel events.
    per_run = len(node_events) // (runs + 1)
    return node_events[per_run:]


def table(title: str, totals: dict[str, float], runs: int) -> str:
    total = sum(totals.values())
    lines = [f"### {title}", "", "| part | ms per run | share |", "|---|---:|---:|"]
    for name, us in sorted(totals.items(), key=lambda kv: -kv[1]):
        lines.append(f"| {name} | {us / runs / 1e3:.1f} | {100 * us / total:.1f} % |")
    lines.append(f"| **total kernel time** | {total / runs / 1e3:.1f} | |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--preset", default="lite", help="random-init preset when the checkpoint is absent")
    parser.add_argument("--k", type=int, default=3, help="0 profiles the keyframe graph")
    parser.add_argument("--size", type=int, nargs=2, default=(384, 1248), metavar=("H", "W"))
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--depth", type=int, default=3)
    parser.add_argument("--within", default="", help="only nodes whose module path starts with this, e.g. model/dom")
    args = parser.parse_args()
    if args.checkpoint.is_file():
        model = load_checkpoint(args.checkpoint)
    else:
        torch.manual_seed(0)
        model = RecSM(RecSMConfig.preset(args.preset)).eval()
    spec = KEYFRAME_SPEC if args.k == 0 else step_spec(args.k)
    height, width = args.size
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / spec.file
        export_unvalidated(model, spec, path, height, width)
        feeds = as_feeds(spec, example_inputs(spec, height, width, seed=1))
        events = profile(path, feeds, args.runs, args.threads)
    by_module: dict[str, float] = defaultdict(float)
    by_op: dict[str, float] = defaultdict(float)
    for event in events:
        if not event["name"].lstrip("/").startswith(args.within):
            continue
        by_module[module_of(event["name"].removesuffix("_kernel_time"), args.depth)] += event["dur"]
        by_op[event["args"]["op_name"]] += event["dur"]
    print(f"## {spec.file} at {height}x{width}, {args.threads} threads, {args.runs} runs\n")
    print(table("by module", by_module, args.runs) + "\n")
    print(table("by op type", by_op, args.runs))


if __name__ == "__main__":
    sys.exit(main())
