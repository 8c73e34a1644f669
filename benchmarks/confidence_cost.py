"""What the confidence head costs: the K step graph with and without it, in the same interleaved rounds.

    python benchmarks/confidence_cost.py [--checkpoint artifacts/recsm-lite.safetensors] [--k 3] [--rounds 9]

Both graphs are exported from the same weights by the export chain (simplified, CPU layout), at 384x1248 by default,
and run on ONNX Runtime's CPU provider with the same threads on the same frames; each round times both (order
alternating), and the ratio is taken within each round (this machine's speed drifts). Prints a markdown table
and writes it to OUT/confidence-cost.md (with the CPU's name).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import torch

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint
from recsm.model.network import RecSM
from recsm_export.export.graphs import step_spec
from recsm_export.export.pipeline import export_unvalidated
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs
from recsm_export.files.staging import write_file_atomically
from recsm_export.runtime.providers import SessionSettings, create_session




def median_ms(run, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        times.append((time.perf_counter() - started) * 1000)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--k", type=int, default=3)
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--repeats", type=int, default=5, help="runs per graph per round (the round's figure is their median)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("artifacts"))
    args = parser.parse_args()

    with_head = load_checkpoint(args.checkpoint)
    if with_head.confidence_head is None:
        raise SystemExit(f"error: {args.checkpoint} has no confidence head")
    without = RecSM(dataclasses.replace(with_head.cfg, confidence_channels=0)).eval()
    without.load_state_dict({k: v for k, v in with_head.state_dict().items() if not k.startswith("confidence_head.")})
    spec = step_spec(args.k)
    inputs = example_inputs(spec, args.height, args.width, seed=1)
    settings = SessionSettings(threads=args.threads)
    sessions = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, model in (("with", with_head), ("without", without)):
            path = export_unvalidated(model, spec.for_model(model), Path(tmp) / f"{name}.onnx", args.height, args.width)
            sessions[name] = create_session(path, settings)
        feeds = as_feeds(spec, inputs)
        for session in sessions.values():  # warm-up
            session.run(None, feeds)
        rows = []
        for round_index in range(args.rounds):
            order = ("with", "without") if round_index % 2 == 0 else ("without", "with")
            figures = {name: median_ms(lambda s=sessions[name]: s.run(None, feeds), args.repeats) for name in order}
            rows.append(figures)
    ratios = [r["with"] / r["without"] for r in rows]
    with_ms = statistics.median(r["with"] for r in rows)
    without_ms = statistics.median(r["without"] for r in rows)
    torch_threads = torch.get_num_threads()
    table = "\n".join([
        f"# The confidence head's cost: K={args.k} step at {args.height}x{args.width}",
        "",
        f"{cpu_name()}, ONNX Runtime CPU provider, fp32, {args.threads} threads; {args.rounds} interleaved rounds of "
        f"{args.repeats} runs each (median per round), the ratio taken within each round. `python benchmarks/confidence_cost.py`.",
        "",
        "| graph | median ms | ratio to without (median, min-max over rounds) |",
        "|---|---:|---:|",
        f"| without the head | {without_ms:.1f} | 1.000 |",
        f"| with the head (confidence output) | {with_ms:.1f} | {statistics.median(ratios):.3f} ({min(ratios):.3f}-{max(ratios):.3f}) |",
        "",
        f"Added: {100 * (statistics.median(ratios) - 1):+.1f} % of the step (torch threads here: {torch_threads}).",
        "",
    ])
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    write_file_atomically(args.out / "confidence-cost.md", table.encode())


if __name__ == "__main__":
    main()
