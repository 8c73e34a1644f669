"""Parameter count and torch CPU forward time per preset at 384x1248, for K = 1 and 3 (and the
keyframe path). A measurement, not a test:

    python benchmarks/model_speed.py [--height 384 --width 1248 --runs 3 --threads 2]
"""

from __future__ import annotations

import argparse
import time

import torch

from recsm import RecSM, RecSMConfig


def median_seconds(fn, runs: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--presets", default="tiny,lite,paper")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, {args.height}x{args.width}, median of {args.runs} runs\n")
    print("| preset | parameters | K=1 step (s) | K=3 step (s) | K=3 / K=1 | keyframe (s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in args.presets.split(","):
        torch.manual_seed(0)
        model = RecSM(RecSMConfig.preset(name)).eval()
        params = sum(p.numel() for p in model.parameters())
        left = torch.rand(1, 3, args.height, args.width) * 255
        right = torch.rand(1, 3, args.height, args.width) * 255
        prev = torch.rand(1, 1, args.height, args.width) * 40
        with torch.no_grad():
            # step(): the state and what is shown, as a deployment computes them
            k1 = median_seconds(lambda: model.step(left, right, prev, k=1), args.runs)
            k3 = median_seconds(lambda: model.step(left, right, prev, k=3), args.runs)
            key = median_seconds(lambda: model.step(left, right, None), args.runs)
        print(f"| {name} | {params:,} | {k1:.3f} | {k3:.3f} | {k3 / k1:.2f} | {key:.3f} |", flush=True)


if __name__ == "__main__":
    main()
