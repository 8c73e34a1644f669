"""What a confidence costs: the K step graph without one, with the learned head and with the analytic map, in the
same interleaved rounds.

    python benchmarks/confidence_cost.py [--checkpoint artifacts/recsm-lite.safetensors] [--k 3] [--rounds 9]

Every graph is exported from the same weights by the export chain (simplified, CPU layout), at 384x1248 by default,
and run on ONNX Runtime's CPU provider with the same threads on the same frames; each round times all of them
(order rotating), and the ratio to the graph without a confidence is taken within each round (this machine's speed
drifts). Prints a markdown table and writes it to OUT/confidence-cost.md (with the CPU's name).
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
from recsm_export.runtime.providers import SessionSettings
from recsm_export.runtime.sessions import create_session




def timed_ms(run, repeats: int) -> tuple[float, float]:
    """(median, best) of `repeats` runs, ms: other load on the machine only ever adds time, so the best run is what
    the graph costs when it has the cores."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        times.append((time.perf_counter() - started) * 1000)
    return statistics.median(times), min(times)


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

    shipped = load_checkpoint(args.checkpoint)
    if shipped.confidence_head is None:
        raise SystemExit(f"error: {args.checkpoint} has no confidence head")
    network = {k: v for k, v in shipped.state_dict().items() if not k.startswith("confidence_head.")}
    models = {}
    for name, overrides in (("without", dict(confidence_channels=0, confidence_map="head")), ("head", dict(confidence_map="head")),
                            ("analytic", dict(confidence_channels=0, confidence_map="analytic"))):
        models[name] = RecSM(dataclasses.replace(shipped.cfg, **overrides)).eval()
        models[name].load_state_dict(shipped.state_dict() if name == "head" else network)
    spec = step_spec(args.k)
    inputs = example_inputs(spec, args.height, args.width, seed=1)
    settings = SessionSettings(threads=args.threads)
    sessions = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, model in models.items():
            path = export_unvalidated(model, spec.for_model(model), Path(tmp) / f"{name}.onnx", args.height, args.width)
            sessions[name] = create_session(path, settings)
        feeds = as_feeds(spec, inputs)
        for session in sessions.values():  # warm-up
            session.run(None, feeds)
        rows = []
        for round_index in range(args.rounds):
            names = list(sessions)
            order = names[round_index % len(names):] + names[:round_index % len(names)]
            rows.append({name: timed_ms(lambda s=sessions[name]: s.run(None, feeds), args.repeats) for name in order})
    ratios = {name: [r[name][0] / r["without"][0] for r in rows] for name in sessions}
    ms = {name: statistics.median(r[name][0] for r in rows) for name in sessions}
    best = {name: min(r[name][1] for r in rows) for name in sessions}
    labels = {"without": "without a confidence", "head": "the learned head (c3)", "analytic": "the analytic map (full resolution)"}
    torch_threads = torch.get_num_threads()
    table = "\n".join([
        f"# What a confidence costs: K={args.k} step at {args.height}x{args.width}",
        "",
        f"{cpu_name()}, ONNX Runtime CPU provider, fp32, {args.threads} threads; {args.rounds} interleaved rounds of "
        f"{args.repeats} runs each (median per round), the ratio taken within each round. `python benchmarks/confidence_cost.py --rounds {args.rounds}`.",
        "",
        "| graph | median ms | ratio to without (median, min-max over rounds) | best ms | best / best without |",
        "|---|---:|---:|---:|---:|",
        *(f"| {labels[name]} | {ms[name]:.1f} | {statistics.median(ratios[name]):.3f} ({min(ratios[name]):.3f}-{max(ratios[name]):.3f}) | "
          f"{best[name]:.1f} | {best[name] / best['without']:.3f} |" for name in sessions),
        "",
        "Added (median of the rounds' ratios; best / best): " + ", ".join(
            f"{labels[name]} {100 * (statistics.median(ratios[name]) - 1):+.1f} % / {100 * (best[name] / best['without'] - 1):+.1f} %"
            for name in sessions if name != "without") + f" of the step (torch threads here: {torch_threads}).",
        "",
    ])
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    write_file_atomically(args.out / "confidence-cost.md", table.encode())


if __name__ == "__main__":
    main()
