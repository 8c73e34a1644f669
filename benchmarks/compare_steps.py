"""Two bundles' step graphs side by side: what an architecture change costs per step. A measurement, not a test:

    python benchmarks/compare_steps.py BASELINE_BUNDLE CANDIDATE_BUNDLE [--k 1,3 --rounds 7 --runs 5 --threads 2]

Both bundles must hold the step graphs named by --k (recsm_k1.onnx, ...) at the same fixed input size.
The graphs are timed in rounds as `run.py` times them (every graph once per round, a block of --runs
runs after a warm-up run), so the machine's drift cancels in the ratios, which are taken inside each
round and shown as median (range over rounds).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from run import per_round, ratio_cell, timed_rounds

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from recsm_export.export.graphs import step_spec  # noqa: E402
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs  # noqa: E402
from recsm_export.runtime.providers import SessionSettings  # noqa: E402
from recsm_export.runtime.sessions import create_session  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("baseline", type=Path)
    parser.add_argument("candidate", type=Path)
    parser.add_argument("--k", default="1,3", help="step graphs to compare, e.g. 1,3")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    ks = [int(k) for k in args.k.split(",")]
    timers, size = {}, None
    for tag, folder in (("baseline", args.baseline), ("candidate", args.candidate)):
        for k in ks:
            path = folder / f"recsm_k{k}.onnx"
            if not path.is_file():
                raise SystemExit(f"{path}: no such graph (export the bundle with --k {args.k})")
            session = create_session(path, SessionSettings(threads=args.threads))
            shape = session.get_inputs()[0].shape
            if not all(isinstance(d, int) for d in shape):
                raise SystemExit(f"{path}: input shape {shape} is symbolic; export the bundles at a fixed size")
            if size not in (None, tuple(shape[-2:])):
                raise SystemExit(f"{path}: input size {tuple(shape[-2:])} differs from {size}; compare graphs of one size")
            size = tuple(shape[-2:])
            feeds = as_feeds(step_spec(k), example_inputs(step_spec(k), *size, seed=1))
            timers[f"{tag}/recsm_k{k}"] = lambda s=session, f=feeds: s.run(None, f)
    times = timed_rounds(timers, args.rounds, args.runs)
    print(f"\nONNX Runtime CPU, {args.threads} threads, {size[0]}x{size[1]}, {args.rounds} rounds of {args.runs} runs\n")
    print("| graph | baseline ms | candidate ms | candidate / baseline |")
    print("|---|---:|---:|---:|")
    for k in ks:
        base, cand = times[f"baseline/recsm_k{k}"], times[f"candidate/recsm_k{k}"]
        print(f"| recsm_k{k} | {1e3 * np.median(base):.1f} | {1e3 * np.median(cand):.1f} | {ratio_cell(per_round(cand, base))} |")
    if len(ks) > 1:
        lo, hi = min(ks), max(ks)
        for tag in ("baseline", "candidate"):
            print(f"{tag}: K={hi} / K={lo} step {ratio_cell(per_round(times[f'{tag}/recsm_k{hi}'], times[f'{tag}/recsm_k{lo}']))}")


if __name__ == "__main__":
    main()
