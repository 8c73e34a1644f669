"""Does a bundle chosen by `recsm-export --budget-ms` hold its budget here? Its runner's step on full-size frames
(StreamRunner.step, frames scaled into the bundle and the disparity back) beside StereoSGBM at full size on the same
frames and cores, in interleaved rounds (recsm_export/export/budget/fit_timing.py), against the budget and the step
the export measured.

    python benchmarks/budget_check.py BUNDLE [--texture-bank runs/textures] [--rounds 7] [--out artifacts]

Writes OUT/budget-check.md.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import cv2

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)
from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width
from recsm_export.export.budget.choice import load_dev_clips
from recsm_export.export.budget.fit_timing import median, ratio_per_round, timed_rounds
from recsm_export.files.staging import write_file_atomically
from recsm_export.runtime import StreamRunner
from recsm_export.runtime.providers import short_name


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundle", type=Path)
    parser.add_argument("--texture-bank", type=Path, default=None)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--out", type=Path, default=Path("artifacts"))
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    runner = StreamRunner.open(args.bundle, threads=args.threads)
    budget = runner.manifest.budget
    if not budget:
        raise SystemExit(f"error: {args.bundle} was not chosen by a budget (its manifest has no 'budget' table)")
    h, w = budget["frame_size"]
    clips, _ = load_dev_clips(h, w, 1, 2, args.texture_bank)
    left, right = clips[0].left[1], clips[0].right[1]
    runner.step(clips[0].left[0], clips[0].right[0])  # the keyframe: what is timed is the step
    matcher = sgbm_for_width(w)
    times = timed_rounds({"runner": lambda: runner.step(left, right), "sgbm": lambda: sgbm_disparity(matcher, left, right)},
                         args.rounds, args.runs, print)
    step, sgbm = median(times["runner"]), median(times["sgbm"])
    ratio = ratio_per_round(times["sgbm"], times["runner"])
    chosen = budget["chosen"]
    against = budget.get("relative_to_sgbm")
    if against:  # --budget-sgbm F: the step must be within F x SGBM's time in the same rounds
        asked = f"`--budget-sgbm {against['factor']:g}` ({budget['budget_ms']:.1f} ms at export: SGBM then {against['sgbm_ms']:.1f} ms)"
        held = ratio["median"] * against["factor"] >= 1.0
    else:
        asked, held = f"`--budget-ms {budget['budget_ms']:g}`", step <= budget["budget_ms"]
    text = "\n".join([
        f"# A budget bundle on this machine: {chosen['height']}x{chosen['width']} K={chosen['k']} for {h}x{w} frames", "",
        f"{cpu_name()}, {args.threads} threads; {args.rounds} interleaved rounds of {args.runs} runs, StereoSGBM (128 "
        f"disparities, the Aloe protocol's settings) at {h}x{w} on the same frames; `python benchmarks/budget_check.py {args.bundle}`.", "",
        "| measure | ms |", "|---|---:|",
        f"| budget: {asked} | {budget['budget_ms']:.1f} |",
        f"| step the export measured ({short_name(chosen['provider'])}) | {chosen['step_ms']:.1f} |",
        f"| StreamRunner.step here ({short_name(runner.provider)}, {runner.stats.precision}) | {step:.1f} |",
        f"| StereoSGBM here | {sgbm:.1f} |", "",
        f"StereoSGBM / step within rounds: {ratio['median']:.2f} ({ratio['min']:.2f}-{ratio['max']:.2f}); the step is "
        f"{'within' if held else 'OVER'} the budget here"
        f"{' (F x SGBM in the same rounds)' if against else ''}.", ""])
    args.out.mkdir(parents=True, exist_ok=True)
    write_file_atomically(args.out / "budget-check.md", text.encode())
    print(text)


if __name__ == "__main__":
    main()
