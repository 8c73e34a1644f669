"""Two bundles' step graphs side by side: what an architecture change costs per step. A measurement, not a test:

    python benchmarks/compare_steps.py BASELINE_BUNDLE CANDIDATE_BUNDLE [--k 1,3 --rounds 7 --runs 5 --threads 2]

Both bundles must hold the step graphs named by --k (recsm_k1.onnx, ...) at the same input size. Every
round times every graph once (a block of --runs runs after a warm-up run), so the machine's drift cancels
in the ratios, which are taken inside each round and shown as median (range over rounds).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from recsm_export.providers import SessionSettings, create_session  # noqa: E402


def block_median(session, feeds: dict, runs: int) -> float:
    session.run(None, feeds)  # warm-up
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        session.run(None, feeds)
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def random_feeds(session, seed: int = 0) -> dict:
    """Images 0..255 and a disparity 0..40 px at the graph's (static) input sizes."""
    rng = np.random.default_rng(seed)
    feeds = {}
    for spec in session.get_inputs():
        if not all(isinstance(d, int) for d in spec.shape):
            raise SystemExit(f"input {spec.name} has a symbolic shape {spec.shape}: export the bundles at a fixed size")
        scale = 40.0 if spec.name == "prev_disp" else 255.0
        feeds[spec.name] = (rng.random(spec.shape, dtype=np.float32) * scale).astype(np.float32)
    return feeds


def spread(values: list[float]) -> str:
    return f"{statistics.median(values):.3f} ({min(values):.3f}-{max(values):.3f})"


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
    sessions = {}
    for tag, folder in (("baseline", args.baseline), ("candidate", args.candidate)):
        for k in ks:
            path = folder / f"recsm_k{k}.onnx"
            if not path.is_file():
                raise SystemExit(f"{path}: no such graph (export the bundle with --k {args.k})")
            sessions[tag, k] = create_session(path, SessionSettings(threads=args.threads))
    feeds = random_feeds(sessions["baseline", ks[0]])
    times = {key: [] for key in sessions}
    for _ in range(args.rounds):
        for key, session in sessions.items():
            times[key].append(block_median(session, feeds, args.runs))
    shape = "x".join(str(d) for d in feeds["left"].shape[-2:])
    print(f"ONNX Runtime CPU, {args.threads} threads, {shape}, {args.rounds} rounds of {args.runs} runs\n")
    print("| graph | baseline ms | candidate ms | candidate / baseline |")
    print("|---|---:|---:|---:|")
    for k in ks:
        base, cand = times["baseline", k], times["candidate", k]
        ratios = [c / b for b, c in zip(base, cand)]
        print(f"| recsm_k{k} | {1000 * statistics.median(base):.1f} | {1000 * statistics.median(cand):.1f} | {spread(ratios)} |")
    if len(ks) > 1:
        lo, hi = min(ks), max(ks)
        for tag in ("baseline", "candidate"):
            ratios = [h / l for l, h in zip(times[tag, lo], times[tag, hi])]
            print(f"\n{tag}: K={hi} / K={lo} step {spread(ratios)}", end="")
        print()


if __name__ == "__main__":
    main()
