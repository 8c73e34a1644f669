"""The speed-accuracy frontier a user can buy by exporting smaller: every candidate size x K x runtime, its step on
full-size frames with the runner's own fitting beside StereoSGBM at full size on the same frames, in one run, and the
accuracy it gives at full size.

    python benchmarks/frontier.py [--checkpoint artifacts/recsm-lite.safetensors] [--out artifacts] [--rounds 7]
                                  [--texture-bank runs/textures] [--aloe DIR] [--dev-clips 6] [--dev-frames 8]

Candidates: the frames' size (384x1248) and smaller ones of the same aspect down to a quarter of the pixels
(recsm_export/export/budget/candidates.py, the sizes `recsm-export --budget-ms` chooses among), K = 1 and 3, on ONNX
Runtime's CPU provider and on OpenVINO (its ONNX Runtime plugin where it offers a device, else its own runtime;
absent, the reason is reported). The graphs are the export chain's (export -> simplify -> CPU layout), unvalidated.

Speed: what StreamRunner.step does for a step frame on a 384x1248 pair (budget/fit_timing.py: both views scaled into
the graph, the step, the photometric check, disparity and confidence scaled back), timed in interleaved rounds with
StereoSGBM (the Aloe protocol's settings, 128 disparities) on the same pair and cores; the ratio SGBM / step is taken
within each round.

Accuracy at full size, closed loop through the ONNX Runtime CPU sessions (fp32 on OpenVINO is the same graph):
- generated dev clips at 384x1248 (recsm/evaluation/dev_set.py; flying clips through a camera rig with a texture
  bank), D1 over frames 1..N-1: what `--budget-ms` chooses by;
- the Aloe protocol (../shared/data/aloe/README.md: 30 frames of 384x512, which the runner scales into graphs
  smaller than them), dense D1 over all frames (SGBM's holes count as errors), and D1 at SGBM's density: our most
  confident pixels, as many as SGBM keeps, against SGBM's own D1 on the pixels it keeps. Reported, never chosen by;
- still-scene flicker: one dev frame seen again and again through sensor noise (sigma 2 gray levels), p99 of
  |d_n - d_(n-1)| over the second half of the frames; SGBM's on the pixels it keeps in both frames.

Writes OUT/frontier.md, OUT/frontier.json and OUT/frontier.png (step ms against Aloe D1 %, SGBM's point, the CPU in
the title).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import onnxruntime as ort
import torch

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)
from recsm.data.aloe import aloe_clip, find_aloe
from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width
from recsm.evaluation.charts import speed_accuracy_chart
from recsm.evaluation.confidence_report import confidence_clip_report
from recsm.evaluation.stability import noisy_still_frames
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint
from recsm_export.export.budget.candidates import build_graphs, candidates, default_sizes, parse_size
from recsm_export.export.budget.choice import BudgetNotMetError, CandidateFigures, budget_steps, choose, load_dev_clips, time_candidates
from recsm_export.export.budget.fit_accuracy import clip_d1, closed_loop
from recsm_export.export.budget.fit_timing import median, ratio_per_round
from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically
from recsm_export.metrics import stereo as metrics
from recsm_export.runtime.providers import CPU, SessionSettings, short_name, status
from recsm_export.runtime.sessions import create_session

OPENVINO = "OpenVINOExecutionProvider"
PROJECT = Path(__file__).resolve().parents[1]


def runtimes() -> tuple[list[str], dict[str, str]]:
    """(the providers to time, provider -> what runs it or why it is absent)."""
    present, described = [CPU], {CPU: f"ONNX Runtime {ort.__version__} CPU provider"}
    state = status(OPENVINO)
    if state.available:
        present.append(OPENVINO)
        described[OPENVINO] = ("OpenVINO's own runtime (" + state.reason + ")" if state.runtime == "openvino"
                               else "the OpenVINO plugin of ONNX Runtime")
    else:
        described[OPENVINO] = f"absent: {state.reason}"
    return present, described


def flicker(keyframe, step, frames: SimpleNamespace, size, multiple) -> float:
    shown, _ = closed_loop(keyframe, step, frames, size, multiple)
    half = len(shown) // 2
    return float(np.median([np.percentile(np.abs(shown[n] - shown[n - 1]), 99) for n in range(half, len(shown))]))


def sgbm_flicker(frames: SimpleNamespace) -> float:
    matcher = sgbm_for_width(frames.left.shape[2])
    shown = [sgbm_disparity(matcher, l, r) for l, r in zip(frames.left, frames.right)]
    half = len(shown) // 2
    gaps = []
    for n in range(half, len(shown)):
        kept = (shown[n] > 0) & (shown[n - 1] > 0)
        gaps.append(np.percentile(np.abs(shown[n] - shown[n - 1])[kept], 99))
    return float(np.median(gaps))


def accuracy(g, dev, aloe, still, sgbm_aloe, multiple, threads) -> dict:
    settings = SessionSettings(CPU, "fp32", threads)
    keyframe, step = create_session(g.keyframe, settings), create_session(g.step, settings)
    size = g.candidate.size
    row = {"dev_d1_per_clip": [clip_d1(closed_loop(keyframe, step, clip, size, multiple)[0], clip) for clip in dev]}
    row["dev_d1"] = float(np.mean(row["dev_d1_per_clip"]))
    if aloe is not None:
        shown, confidence = closed_loop(keyframe, step, aloe, size, multiple)
        row["aloe_d1"] = clip_d1(shown, aloe, first=0)
        if confidence is not None:
            report = confidence_clip_report(shown, confidence, aloe, sgbm_aloe, first_frame=0)
            row["aloe_d1_at_sgbm_density"], row["aloe_ause"] = report["d1_at_sgbm_density"], report["ause"]
            row["sgbm_pooled"] = report["sgbm"]  # its density and pooled D1 on the pixels it keeps (the same for every row)
    row["still_flicker_p99_px"] = flicker(keyframe, step, still, size, multiple)
    return row


def sgbm_accuracy(dev, aloe, still) -> tuple[dict, np.ndarray | None]:
    matcher = sgbm_for_width(dev[0].left.shape[2])
    per_clip = []
    for clip in dev:
        shown = np.stack([sgbm_disparity(matcher, l, r) for l, r in zip(clip.left, clip.right)])
        per_clip.append(clip_d1(shown, clip))
    row, shown_aloe = {"dev_d1_per_clip": per_clip, "dev_d1": float(np.mean(per_clip))}, None
    if aloe is not None:
        aloe_matcher = sgbm_for_width(aloe.left.shape[2])
        shown_aloe = np.stack([sgbm_disparity(aloe_matcher, l, r) for l, r in zip(aloe.left, aloe.right)])
        row["aloe_d1"] = clip_d1(shown_aloe, aloe, first=0)  # holes (0) are errors
        # Its D1 on the pixels it keeps, the mean over frames (variants_chart.py's figure); the pooled one and its
        # density come from the confidence report, where ours at that density is pooled the same way.
        row["aloe_d1_on_kept"] = float(np.mean([metrics.d1(p, aloe.disparity[t], aloe.valid[t] & (p > 0)) for t, p in enumerate(shown_aloe)]))
    row["still_flicker_p99_px"] = sgbm_flicker(still)
    return row, shown_aloe


def percent(value) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def markdown(results: dict) -> str:
    sg = results["sgbm"]
    lines = [f"# Speed-accuracy frontier: export size x K x runtime, {results['frame_size'][0]}x{results['frame_size'][1]} frames",
             "", f"{results['cpu']}, {results['threads']} threads; {results['rounds']} interleaved rounds of {results['runs']} runs "
             f"per timer (median per round), StereoSGBM in the same rounds; ratios within each round, median (range). "
             f"`python benchmarks/frontier.py` ({results['created']}, {results['seconds']:.0f} s).", "",
             "Runtimes: " + "; ".join(f"{short_name(p)}: {what}" for p, what in results["runtimes"].items()), "",
             f"Accuracy at full size, closed loop through the CPU sessions: dev = {results['dev_clips']['clips']} generated "
             f"dev clips ({results['dev_clips']['kind']}) of {results['dev_clips']['frames']} frames at "
             f"{results['frame_size'][0]}x{results['frame_size'][1]}, D1 over frames 1..N-1 (what --budget-ms chooses by); "
             f"Aloe = its protocol's {results['aloe_frames']} frames of 384x512, D1 over all, holes as errors "
             "(dense), and at SGBM's density (our most confident pixels, as many as SGBM keeps: "
             f"{percent(sg.get('aloe_density'))} %) against SGBM's D1 on the pixels it keeps; flicker = p99 |d_n - d_(n-1)| px "
             f"on a still dev frame seen {results['still_frames']} times through sensor noise (sigma 2).", "",
             "![frontier](frontier.png)", "",
             "| graph | K | runtime | step ms | SGBM / step | fps | dev D1 % | Aloe D1 % dense | Aloe D1 % at SGBM's density | still flicker p99 px |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for row in results["rows"]:
        r = row["ratio_sgbm_over_step"]
        lines.append(f"| {row['height']}x{row['width']} | {row['k']} | {short_name(row['provider'])} | {row['step_ms']:.1f} | "
                     f"{r['median']:.2f} ({r['min']:.2f}-{r['max']:.2f}) | {1e3 / row['step_ms']:.1f} | {percent(row['dev_d1'])} | "
                     f"{percent(row.get('aloe_d1'))} | {percent(row.get('aloe_d1_at_sgbm_density'))} | {row['still_flicker_p99_px']:.2f} |")
    lines.append(f"| StereoSGBM at {results['frame_size'][0]}x{results['frame_size'][1]} | - | OpenCV {cv2.__version__} | {sg['step_ms']:.1f} | 1 | "
                 f"{1e3 / sg['step_ms']:.1f} | {percent(sg['dev_d1'])} (holes as errors) | {percent(sg.get('aloe_d1'))} | "
                 f"{percent(sg.get('aloe_d1_on_kept_pooled'))} (on the {percent(sg.get('aloe_density'))} % it keeps; per-frame mean "
                 f"{percent(sg.get('aloe_d1_on_kept'))}) | {sg['still_flicker_p99_px']:.2f} (kept pixels) |")
    lines += ["", "## Which bundle for which budget (the --budget-ms rule on these figures: the lowest dev D1 within the budget)", "",
              "| budget (ms per frame) | bundle | runtime | step ms | dev D1 % | Aloe D1 % dense / at SGBM's density |", "|---|---|---|---:|---:|---:|"]
    steps = results["budget_steps"]
    if steps:
        lines.append(f"| under {steps[0]['step_ms']:.0f} | none: `recsm-export --budget-ms` refuses | | | | |")
    for index, row in enumerate(steps):
        upper = f"-{steps[index + 1]['step_ms']:.0f}" if index + 1 < len(steps) else " and more"
        lines.append(f"| {row['step_ms']:.0f}{upper} | {row['height']}x{row['width']} K={row['k']} | {short_name(row['provider'])} | "
                     f"{row['step_ms']:.1f} | {percent(row['dev_d1'])} | {percent(row.get('aloe_d1'))} / {percent(row.get('aloe_d1_at_sgbm_density'))} |")
    at = results["at_sgbm_budget"]
    if at:
        lines += ["", f"`--budget-ms {sg['step_ms']:.0f}` (StereoSGBM's time here) picks {at['height']}x{at['width']} K={at['k']} on "
                  f"{short_name(at['provider'])}: step {at['step_ms']:.1f} ms, {at['ratio_sgbm_over_step']['median']:.2f}x SGBM's speed "
                  f"in the same rounds; Aloe D1 {percent(at.get('aloe_d1'))} % dense against SGBM's {percent(sg.get('aloe_d1'))} % "
                  f"(holes counted), {percent(at.get('aloe_d1_at_sgbm_density'))} % at SGBM's density against SGBM's "
                  f"{percent(sg.get('aloe_d1_on_kept_pooled'))} % on the pixels it keeps (pooled; the mean over frames "
                  f"{percent(sg.get('aloe_d1_on_kept'))} %)."]
    else:
        lines += ["", f"No candidate's step is within StereoSGBM's {sg['step_ms']:.0f} ms here."]
    return "\n".join(lines) + "\n"


def chart(results: dict, path: Path) -> None:
    """Step ms against Aloe D1 %: each bundle on its fastest runtime (the one the runner picks), and StereoSGBM."""
    fastest = {}
    for row in results["rows"]:
        key = (row["height"], row["width"], row["k"])
        if key not in fastest or row["step_ms"] < fastest[key]["step_ms"]:
            fastest[key] = row
    used = sorted({short_name(r["provider"]) for r in fastest.values()})
    points = [(f"{h}x{w} K={k}", r["step_ms"], 100 * r["aloe_d1"]) for (h, w, k), r in fastest.items()]
    points.append(("StereoSGBM", results["sgbm"]["step_ms"], 100 * results["sgbm"]["aloe_d1"]))
    h, w = results["frame_size"]
    speed_accuracy_chart(points, path, f"step on {h}x{w} frames (runner's fit; fp32 on {', '.join(used)}, each bundle's fastest) "
                                       f"against Aloe D1, dense;\nStereoSGBM at {h}x{w} in the same rounds. {results['threads']} "
                                       f"threads, {results['cpu']}")


def write_outputs(results: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    text = markdown(results)
    write_file_atomically(out / "frontier.md", text.encode())
    write_file_atomically(out / "frontier.json", json_text(results, indent=1).encode())
    if results["aloe_frames"]:
        chart(results, out / "frontier.png")
    print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--out", type=Path, default=Path("artifacts"))
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=1248)
    parser.add_argument("--sizes", default=None, help="comma-separated HxW (default: the --budget-ms candidates)")
    parser.add_argument("--k", default="1,3")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--runs", type=int, default=3, help="timed runs per block")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--texture-bank", type=Path, default=PROJECT / "runs" / "textures")
    parser.add_argument("--dev-clips", type=int, default=6)
    parser.add_argument("--dev-frames", type=int, default=8)
    parser.add_argument("--aloe", type=Path, default=None, help="folder with aloeL.jpg, aloeR.jpg, aloeGT.png")
    parser.add_argument("--still-frames", type=int, default=12)
    parser.add_argument("--redraw", action="store_true", help="measure nothing: write OUT/frontier.md and .png again from OUT/frontier.json")
    args = parser.parse_args()
    if args.redraw:
        write_outputs(json.loads((args.out / "frontier.json").read_text()), args.out)
        return
    started = time.perf_counter()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)  # StereoSGBM on the same cores as the graphs
    model = load_checkpoint(args.checkpoint)
    multiple = model.cfg.size_multiple
    sizes = [parse_size(s) for s in args.sizes.split(",")] if args.sizes else default_sizes(args.height, args.width, multiple)
    listed = candidates(sizes, [int(k) for k in args.k.split(",")])
    providers, described = runtimes()
    bank = args.texture_bank if (args.texture_bank / "bank.json").is_file() else None
    dev, dev_described = load_dev_clips(args.height, args.width, args.dev_clips, args.dev_frames, bank)
    try:
        aloe = aloe_clip(find_aloe(args.aloe))
    except (FileNotFoundError, ValueError) as error:
        print(f"note: no Aloe figures: {error}")
        aloe = None
    rng = np.random.default_rng(0)
    still = SimpleNamespace(left=noisy_still_frames(dev[0].left[0], args.still_frames, 2.0, rng),
                            right=noisy_still_frames(dev[0].right[0], args.still_frames, 2.0, rng))
    left, right = dev[0].left[1], dev[0].right[1]
    matcher = sgbm_for_width(args.width)
    with tempfile.TemporaryDirectory(prefix="recsm-frontier-") as tmp:
        graphs = build_graphs(model, listed, Path(tmp), log=print)
        times, extra = time_candidates(graphs, providers, left, right, multiple, args.threads, args.rounds, args.runs,
                                       extra={"sgbm": lambda: sgbm_disparity(matcher, left, right)}, log=print)
        print("accuracy")
        sgbm, sgbm_aloe = sgbm_accuracy(dev, aloe, still)
        scores = {g.candidate: accuracy(g, dev, aloe, still, sgbm_aloe, multiple, args.threads) for g in graphs}
    sgbm.update(step_ms=median(extra["sgbm"]), rounds_ms=extra["sgbm"])
    rows, figures = [], []
    for g in graphs:
        c = g.candidate
        for provider in providers:
            t = times[(provider, c)]
            rows.append({"height": c.height, "width": c.width, "k": c.k, "provider": provider, "step_ms": median(t), "rounds_ms": t,
                         "ratio_sgbm_over_step": ratio_per_round(extra["sgbm"], t), **scores[c]})
        figures.append(CandidateFigures(c, {p: median(times[(p, c)]) for p in providers}, scores[c]["dev_d1"]))

    def row_of(figure: CandidateFigures) -> dict:
        provider = figure.fastest[0]
        return next(r for r in rows if (r["height"], r["width"], r["k"], r["provider"]) == (*figure.candidate.size, figure.candidate.k, provider))

    try:
        at_sgbm = row_of(choose(figures, sgbm["step_ms"], (args.height, args.width)))
    except BudgetNotMetError:  # none within SGBM's time
        at_sgbm = None
    pooled = next((r["sgbm_pooled"] for r in rows if "sgbm_pooled" in r), None)
    if pooled:
        sgbm.update(aloe_density=pooled["density"], aloe_d1_on_kept_pooled=pooled["d1"])
    results = {"cpu": cpu_name(), "threads": args.threads, "rounds": args.rounds, "runs": args.runs,
               "created": time.strftime("%Y-%m-%d %H:%M"), "checkpoint": str(args.checkpoint), "preset": model.cfg.preset,
               "frame_size": [args.height, args.width], "runtimes": described, "dev_clips": dev_described,
               "aloe_frames": 0 if aloe is None else len(aloe), "still_frames": args.still_frames,
               "versions": {"onnxruntime": ort.__version__, "opencv": cv2.__version__, "torch": torch.__version__},
               "rows": rows, "sgbm": sgbm, "budget_steps": [row_of(f) for f in budget_steps(figures)], "at_sgbm_budget": at_sgbm}
    results["seconds"] = time.perf_counter() - started
    write_outputs(results, args.out)


if __name__ == "__main__":
    main()
