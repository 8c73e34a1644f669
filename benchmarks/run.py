"""One side-by-side benchmark run: every speed ratio the toolkit reports, measured together.

    python benchmarks/run.py [--checkpoint artifacts/recsm-lite.safetensors] [--out artifacts]
                             [--stream-bundle BUNDLE] [--variants-bundle BUNDLE] [--runs 5] [--threads 2]

Prints a markdown table and writes OUT/benchmarks.md and OUT/benchmarks.json (the chart, OUT/benchmarks.png, is
benchmarks/variants_chart.py's)
(latency against K and against resolution).

Timings on a shared machine drift by 10-30 % within minutes, so every graph is exported first and
then timed in --rounds rounds: each round times every ONNX Runtime session and torch module once,
as a block of --runs runs after one warm-up run (a block is how a deployment runs a graph; the
warm-up lets the previous block's spinning worker threads go idle). A time is the median over
rounds of the block medians, and each ratio is taken inside a round, between blocks a few seconds
apart, and reported as the median over rounds with its range: drift cancels in the ratio. The
matrix-multiply floor is one more timer in every round, so each round's efficiency is taken
against that round's rate, and StereoSGBM is one more, so its ratio to every step is a ratio within rounds.

With --variants-bundle (a bundle exported with `--precision fp32,bf16,int8,fp16`) every precision
variant it lists is timed in the same rounds, and run end to end through recsm-run on the sample clip.

With --compare CHECKPOINT (repeatable; another preset's weights, e.g. `cpu`) each one's K=3 step is timed in the
same rounds, and every RecSM beside StereoSGBM is scored on the Aloe clip (closed loop, K=3, recsm-eval's
protocol): one table and one picture of speed against accuracy (OUT/benchmarks-speed-accuracy.png).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from flops import count_flops  # noqa: E402
from full_range_reference import REFERENCES  # noqa: E402
from precision_variants import end_to_end, variant_timers  # noqa: E402
from profile_layers import profile  # noqa: E402

from recsm_export.files.json_text import json_text  # noqa: E402
from recsm import RecSM, RecSMConfig, load_checkpoint  # noqa: E402
from recsm.model.checkpoint import SHIPPED_CHECKPOINT  # noqa: E402
from recsm.evaluation.baselines import sgbm_disparity, sgbm_matcher  # noqa: E402
from recsm_export.files.staging import write_file_atomically  # noqa: E402
from recsm_export.export.cpu_layout import align_for_blocked_layout  # noqa: E402
from recsm_export.export.graphs import KEYFRAME_SPEC, graph_module, step_spec  # noqa: E402
from recsm_export.export.pipeline import export_unvalidated  # noqa: E402
from recsm_export.export.simplify import simplify_graph  # noqa: E402
from recsm_export.export.torch_to_onnx import as_feeds, example_inputs  # noqa: E402
from recsm_export.runtime.providers import SessionSettings, short_name  # noqa: E402
from recsm_export.runtime.sessions import create_session  # noqa: E402

RESOLUTIONS = ((192, 640), (384, 1248), (768, 2496))
MAIN = (384, 1248)


def median_time(fn, runs: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return float(np.median(times))


MATMUL_SIZE, MATMUL_REPEATS = 1024, 8


def matmul_timer():
    """A callable doing MATMUL_REPEATS float32 1024^2 matrix products (torch/MKL, torch's thread count),
    timed in every round beside the graphs: the machine's sustained rate drifts as much as they do."""
    a, b = torch.rand(MATMUL_SIZE, MATMUL_SIZE), torch.rand(MATMUL_SIZE, MATMUL_SIZE)

    def run():
        for _ in range(MATMUL_REPEATS):
            torch.mm(a, b)
    return run


def matmul_gflops(seconds: float) -> float:
    return 2 * MATMUL_SIZE**3 * MATMUL_REPEATS / seconds / 1e9


def ort_session(path: Path, threads: int, provider: str = "CPUExecutionProvider", precision: str = "fp32"):
    return create_session(path, SessionSettings(provider, precision, threads))


class _Module(torch.nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, left, right):
        return self.net(left, right)


def export_reference(model: torch.nn.Module, path: Path, height: int, width: int) -> Path:
    left, right = example_inputs(KEYFRAME_SPEC, height, width)
    with torch.no_grad():
        torch.onnx.export(_Module(model).eval(), (left, right), str(path), input_names=["left", "right"],
                          output_names=["disp"], opset_version=17, dynamo=False)
    simplify_graph(path)
    align_for_blocked_layout(path)  # the same chain as RecSM's graphs
    return path


def graph_timers(model: RecSM, resolutions, tmp: Path, threads: int) -> tuple[dict, dict]:
    """Export every graph (and the full-range references) first; -> (name -> a callable that runs it once,
    name -> its row of static figures). Torch eager timers only at the main resolution."""
    timers, rows = {}, {}
    for height, width in resolutions:
        specs = [KEYFRAME_SPEC, step_spec(1), step_spec(2), step_spec(3)] if (height, width) == MAIN else [KEYFRAME_SPEC, step_spec(1), step_spec(3)]
        for spec in specs:
            key = f"{height}x{width}_{spec.file}"
            path = tmp / key
            export_unvalidated(model, spec, path, height, width)
            inputs = example_inputs(spec, height, width, seed=1)
            feeds = as_feeds(spec, inputs)
            session = ort_session(path, threads)
            timers[key] = lambda session=session, feeds=feeds: session.run(None, feeds)
            if (height, width) == MAIN:
                module = graph_module(model, spec)
                timers[f"torch_{key}"] = lambda module=module, inputs=inputs: module(*inputs)
            flops = count_flops(path)
            rows[key] = {"file": spec.file, "k": spec.k, "height": height, "width": width,
                         "conv_matmul_gflop": flops.conv_matmul_flops / 1e9, "other_gop": flops.other_elementwise_ops / 1e9}
    feeds = as_feeds(KEYFRAME_SPEC, example_inputs(KEYFRAME_SPEC, *MAIN, seed=1))
    for index, (name, reference_class) in enumerate(REFERENCES.items()):
        path = export_reference(reference_class(model.cfg).eval(), tmp / f"full_range_{index}.onnx", *MAIN)
        session = ort_session(path, threads)
        timers[f"reference_{index}"] = lambda session=session: session.run(None, feeds)
        rows[f"reference_{index}"] = {"name": name, "conv_matmul_gflop": count_flops(path).conv_matmul_flops / 1e9}
    return timers, rows


OP_GROUPS = {"convolutions": ("Conv", "FusedConv"), "correlation matmuls": ("MatMul", "FusedMatMul"),
             "cost lookups (gathers)": ("GatherElements", "Gather"),
             "layout (reorders, transposes, slices, concats)": ("ReorderInput", "ReorderOutput", "Transpose", "Slice", "Concat", "Split", "Pad", "DepthToSpace")}


def compared_timers(paths: list[Path], tmp: Path, threads: int) -> tuple[dict, dict, dict]:
    """The K=3 step graph of each checkpoint at the main size -> (key -> timer, key -> row, key -> model)."""
    timers, rows, models = {}, {}, {}
    spec = step_spec(3)
    for index, checkpoint in enumerate(paths):
        model = load_checkpoint(checkpoint)
        if model.cfg.num_scs < 3:
            raise SystemExit(f"--compare {checkpoint}: {model.cfg.num_scs} SCS blocks, and the comparison is of K=3 steps")
        key = f"compare_{index}"
        path = tmp / f"{key}.onnx"
        export_unvalidated(model, spec, path, *MAIN)
        session, feeds = ort_session(path, threads), as_feeds(spec, example_inputs(spec, *MAIN, seed=1))
        timers[key] = lambda session=session, feeds=feeds: session.run(None, feeds)
        rows[key] = {"checkpoint": str(checkpoint), "preset": model.cfg.preset, "conv_matmul_gflop": count_flops(path).conv_matmul_flops / 1e9}
        models[key] = model
    return timers, rows, models


def aloe_scores(models: dict[str, RecSM]) -> dict | None:
    """Aloe D1 % (closed loop, K=3, means over all frames, holes count as errors) per model and for StereoSGBM; None without the clip."""
    from recsm.data.aloe import aloe_clip, find_aloe
    from recsm.evaluation.closed_loop import real_clip_report

    try:
        clip = aloe_clip(find_aloe())
    except (FileNotFoundError, ValueError) as error:
        print(f"note: no speed-accuracy figures: {error}")
        return None
    scores = {}
    for key, model in models.items():
        summary = real_clip_report(model, clip, [3])["summary"]
        scores[key], scores["sgbm"] = 100 * summary["recsm_k3"]["d1"], 100 * summary["sgbm"]["d1"]  # SGBM the same each time
    return scores


def speed_accuracy_plot(points: list[tuple[str, float, float | None]], path: Path,
                        title: str = "speed against accuracy: 384x1248, ORT CPU fp32 / StereoSGBM, same cores and rounds") -> None:
    """ms per frame (x) against Aloe D1 % (y); a method without a D1 (an untrained reference) is a dashed vertical line."""
    from recsm.evaluation.charts import speed_accuracy_chart

    speed_accuracy_chart(points, path, title)


def where_time_goes(path: Path, feeds: dict, threads: int, runs: int = 5) -> dict:
    """ONNX Runtime's profiler on one graph: share of kernel time per op group, and kernel time per run."""
    events = profile(path, feeds, runs, threads)
    shares = {group: 0.0 for group in OP_GROUPS}
    shares["elementwise and reductions"] = 0.0
    for event in events:
        op = event["args"]["op_name"]
        group = next((g for g, ops in OP_GROUPS.items() if op in ops), "elementwise and reductions")
        shares[group] += event["dur"]
    total = sum(shares.values())
    return {"kernel_ms_per_run": total / runs / 1e3, "kernels_per_run": len(events) // runs,
            "shares": {g: v / total for g, v in shares.items()}}


def timed_rounds(timers: dict[str, object], rounds: int, runs: int) -> dict[str, list[float]]:
    """name -> one block median per round; every timer runs once per round, in a fixed order."""
    times: dict[str, list[float]] = {name: [] for name in timers}
    for index in range(rounds):
        for name, fn in timers.items():
            times[name].append(median_time(fn, runs, warmup=1))
        print(f"round {index + 1}/{rounds}: " + ", ".join(f"{n} {t[-1] * 1e3:.0f} ms" for n, t in times.items()), flush=True)
    return times


def per_round(numerator: list[float], denominator: list[float]) -> dict:
    ratios = [a / b for a, b in zip(numerator, denominator)]
    return {"median": float(np.median(ratios)), "min": min(ratios), "max": max(ratios), "rounds": ratios}


def ratio_cell(ratio: dict) -> str:
    return f"{ratio['median']:.2f} ({ratio['min']:.2f}-{ratio['max']:.2f})"


def stream_figures(bundle: Path, video: Path, threads: int, memory_frames: int, pairs: int) -> dict:
    from stream_throughput import check_length, memory_growth, model_disparities, paired_throughput, read_all

    from recsm_export.runtime.runner import load_manifest

    manifest = load_manifest(bundle)
    k = max(manifest.step_graphs)
    frames = [(record.left, record.right) for record in read_all(video)]
    check_length(video, len(frames))
    disparities = model_disparities(bundle, frames, k, threads)
    cores = threads or os.cpu_count() or 1
    throughput = paired_throughput(bundle, manifest, video, frames, disparities, k, threads, cores, pairs, {})
    at_50, at_n = memory_growth(bundle, video, k, memory_frames, threads)
    return {"bundle": str(bundle), "k": k, **{key: value for key, value in throughput.items() if key != "rows"},
            "rss_after_50_mb": at_50, "rss_after_n_mb": at_n, "memory_frames": memory_frames, "growth_mb": at_n - at_50}


def where_the_rest_goes(results: dict, k3_row: dict) -> str:
    p = results["profile_k3"]
    shares = ", ".join(f"{name} {100 * share:.0f} %" for name, share in sorted(p["shares"].items(), key=lambda kv: -kv[1]))
    conv_rate = k3_row["conv_matmul_gflop"] / (p["kernel_ms_per_run"] * p["shares"]["convolutions"] / 1e3 + 1e-12)
    return (f"Where the rest goes (ONNX Runtime's profiler on the K=3 graph, one more session after the rounds; "
            f"`benchmarks/profile_layers.py` for detail): {p['kernel_ms_per_run']:.0f} ms of kernel time per run, of it {shares}. "
            f"The FLOPs are nearly all in the convolutions, which ran at about {conv_rate:.0f} GFLOP/s under the profiler "
            f"({100 * conv_rate / results['matmul_gflops']:.0f} % of the floor); the other groups are memory-bound work with "
            f"almost no FLOPs, so they and the time between kernels (scheduling {p['kernels_per_run']} kernels per run over the threads) are "
            "where the efficiency goes.")


def markdown(results: dict) -> str:
    g = {(r["file"], r["height"], r["width"]): r for r in results["graphs"]}
    main = lambda f: g[(f, *MAIN)]
    rate = results["matmul_gflops"]
    ratios = results["ratios"]
    lines = [f"# Benchmarks ({results['machine']})", "",
             f"One run of `python benchmarks/run.py`, {results['threads']} threads for torch and ONNX Runtime, "
             f"{results['created']}. Weights: {results['weights']}. Every graph is timed in {results['rounds']} rounds "
             f"(a block of {results['runs']} runs per graph per round); times are medians over rounds, ratios are taken "
             "inside each round and shown as median (range over rounds).", "",
             "## ONNX Runtime CPU vs torch eager (lite, 384x1248)", "",
             "| graph | ORT ms | torch ms | torch / ORT (>= 1.5) | GFLOP (conv+matmul) | other Gop | efficiency vs matmul floor |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for f in ("init.onnx", "recsm_k1.onnx", "recsm_k2.onnx", "recsm_k3.onnx"):
        r = main(f)
        e = r["efficiency"]
        lines.append(f"| {f} | {r['ort_s'] * 1e3:.1f} | {r['torch_s'] * 1e3:.1f} | {ratio_cell(ratios['torch_over_ort'][f])} | "
                     f"{r['conv_matmul_gflop']:.2f} | {r['other_gop']:.2f} | {100 * e['median']:.0f} % ({100 * e['min']:.0f}-{100 * e['max']:.0f}) |")
    k3 = main("recsm_k3.onnx")["ort_s"]
    references = results["full_range_references"]
    lines += ["", "## Ratios", "", "| ratio | measured | target |", "|---|---:|---:|",
              f"| K=3 step / K=1 step | {ratio_cell(ratios['k3_over_k1'])} | <= 1.7 (paper: 0.054/0.032) |",
              f"| StereoSGBM / K=3 step (ORT CPU fp32) | {ratio_cell(ratios['sgbm_over_k3'])} | >= 1.5 for the fastest variant (below) |"]
    for name in references:
        target = ">= 3" if "3-D" in name else "(for perspective)"
        lines.append(f"| {name} / K=3 step | {ratio_cell(ratios['reference_over_k3'][name])} | {target} |")
    if "k3_768x2496_over_384x1248" in ratios:
        t = ratios["k3_768x2496_over_384x1248"]
        lines.append(f"| K=3 time 768x2496 / 384x1248 (pixel ratio 4.0) | {ratio_cell(t)} ({t['median'] / 4:.2f} x pixels) | <= 1.1 x pixels |")
    floors = results["matmul_gflops_rounds"]
    lines += ["", f"Matrix-multiply floor: {rate:.1f} GFLOP/s ({min(floors):.0f}-{max(floors):.0f} over rounds) sustained float32 "
              f"(torch.mm {MATMUL_SIZE}^2, same threads), timed in every round beside the graphs.",
              "Efficiency = (conv + matmul FLOPs / that round's rate) / that round's time; median (range) over rounds.", "",
              where_the_rest_goes(results, main("recsm_k3.onnx")), "",
              "## Resolution scaling (ONNX Runtime CPU, ms)", "", "| graph | " + " | ".join(f"{h}x{w}" for h, w in RESOLUTIONS) + " |",
              "|---|" + "---:|" * len(RESOLUTIONS)]
    for f in ("init.onnx", "recsm_k1.onnx", "recsm_k3.onnx"):
        cells = [f"{g[(f, h, w)]['ort_s'] * 1e3:.0f}" if (f, h, w) in g else "-" for h, w in RESOLUTIONS]
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    sg = results["sgbm"]
    lines += ["", "## Against StereoSGBM (3-way, 128 disparities) and the full-range reference, 384x1248", "",
              "| method | ms | D1 on held-out clips (closed loop, recsm-eval) |", "|---|---:|---:|",
              f"| RecSM K=3 step (ORT CPU) | {k3 * 1e3:.0f} | {results['accuracy'].get('recsm_k3', '-')} |",
              f"| RecSM keyframe (ORT CPU) | {main('init.onnx')['ort_s'] * 1e3:.0f} | - |",
              *(f"| {name} (ORT CPU, untrained; {ref['conv_matmul_gflop']:.0f} GFLOP) | {ref['ort_s'] * 1e3:.0f} | - |" for name, ref in references.items()),
              f"| StereoSGBM | {sg['s'] * 1e3:.0f} | {results['accuracy'].get('sgbm', '-')} |"]
    if results.get("speed_accuracy"):
        lines += speed_accuracy_markdown(results)
    if results.get("variants"):
        lines += variants_markdown(results)
    if results.get("stream"):
        s = results["stream"]
        lines += ["", f"## recsm-run end to end ({s['bundle']}, K={s['k']})", "", "| measure | value |", "|---|---:|",
                  f"| recsm-run frames/s | {s['recsm_run_fps']:.2f} |", f"| bare session.run frames/s | {s['bare_fps']:.2f} |",
                  f"| ratio (>= 0.9), median of {s['pairs']} back-to-back pairs (range) | {s['ratio']:.3f} ({s['ratio_min']:.3f}-{s['ratio_max']:.3f}) |",
                  f"| decoding the source / writing the KITTI PNG, CPU ms per frame | {s['decode_cpu_ms']:.1f} / {s['png_cpu_ms']:.1f} |",
                  f"| both, as a share of the {results['threads']} cores at the bare loop's rate (ratio ceiling 1 / (1 + share)) | "
                  f"{100 * s['io_share_of_cores']:.0f} % ({s['ratio_ceiling']:.2f}) |",
                  f"| RSS growth 50 -> {s['memory_frames']} frames (< 5 MB) | {s['growth_mb']:.2f} MB |"]
    return "\n".join(lines) + "\n"


def speed_accuracy_points(results: dict) -> list[tuple[str, float, float | None]]:
    """(name, ms per frame, Aloe D1 % or None) for the picture: the main weights' K=3 step, each compared one's, SGBM, the references."""
    scores = results["speed_accuracy"]["aloe_d1_percent"] or {}
    k3 = next(r for r in results["graphs"] if r["file"] == "recsm_k3.onnx" and (r["height"], r["width"]) == MAIN)
    points = [(f"RecSM {results['preset']} K=3", 1e3 * k3["ort_s"], scores.get("main"))]
    points += [(f"RecSM {row['preset']} K=3", 1e3 * row["ort_s"], scores.get(row["checkpoint"])) for row in results["speed_accuracy"]["rows"]]
    points.append(("StereoSGBM", 1e3 * results["sgbm"]["s"], scores.get("sgbm")))
    points += [(name, 1e3 * ref["ort_s"], None) for name, ref in results["full_range_references"].items()]
    return points


def speed_accuracy_markdown(results: dict) -> list[str]:
    sa, ratios = results["speed_accuracy"], results["ratios"]  # "main K=3 / step" > 1: that step is faster than the main one
    scores = sa["aloe_d1_percent"] or {}
    cell = lambda value: "-" if value is None else f"{value:.2f}"  # noqa: E731
    lines = ["", "## Speed against accuracy (384x1248, ORT CPU fp32, same rounds; Aloe: closed loop K=3, recsm-eval's protocol)", "",
             "![speed against accuracy](benchmarks-speed-accuracy.png)", "",
             "| method | K=3 step ms | StereoSGBM / step (>= 1.5) | main K=3 / step | GFLOP | Aloe D1 % |", "|---|---:|---:|---:|---:|---:|"]
    k3 = next(r for r in results["graphs"] if r["file"] == "recsm_k3.onnx" and (r["height"], r["width"]) == MAIN)
    lines.append(f"| {results['weights']} ({results['preset']}) | {1e3 * k3['ort_s']:.0f} | {ratio_cell(ratios['sgbm_over_k3'])} | 1 | "
                 f"{k3['conv_matmul_gflop']:.2f} | {cell(scores.get('main'))} |")
    for row in sa["rows"]:
        lines.append(f"| {row['checkpoint']} ({row['preset']}) | {1e3 * row['ort_s']:.0f} | {ratio_cell(row['sgbm_over_step'])} | "
                     f"{ratio_cell(row['main_k3_over_step'])} | {row['conv_matmul_gflop']:.2f} | {cell(scores.get(row['checkpoint']))} |")
    lines.append(f"| StereoSGBM | {1e3 * results['sgbm']['s']:.0f} | 1 | {ratio_cell(per_round(k3['ort_rounds_s'], results['sgbm']['rounds_s']))} | "
                 f"- | {cell(scores.get('sgbm'))} |")
    for name, ref in results["full_range_references"].items():
        lines.append(f"| {name} (untrained) | {1e3 * ref['ort_s']:.0f} | {ratio_cell(per_round(results['sgbm']['rounds_s'], ref['ort_rounds_s']))} | "
                     f"{ratio_cell(per_round(k3['ort_rounds_s'], ref['ort_rounds_s']))} | {ref['conv_matmul_gflop']:.0f} | - |")
    return lines


def variants_markdown(results: dict) -> list[str]:
    v = results["variants"]
    lines = ["", f"## Precision variants of the K=3 step ({v['bundle']}), StereoSGBM in the same rounds", "",
             "Each variant passed numerical validation against torch fp32 and the accuracy gate (closed-loop D1 within "
             f"+{v['margin_points']:g} points of the CPU fp32 graphs' on the held-out synthetic seeds and the Aloe clip, "
             "frames placed into the bundle's size as the runner places them).", "",
             "| variant | step ms | SGBM / step (>= 1.5) | CPU fp32 / step | gate D1 synthetic % | gate D1 Aloe % | recsm-run fps (sample) | sample D1 % |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    e2e = {row["key"]: row for row in v["end_to_end"]}
    for row in v["rows"]:
        run = e2e.get(row["key"], {})
        aloe = row["gate_aloe_d1_percent"]
        lines.append(f"| {row['key'].removeprefix('variant ')} | {row['s'] * 1e3:.1f} | {ratio_cell(row['sgbm_over_step'])} | "
                     f"{ratio_cell(row['cpu_fp32_over_step'])} | {row['gate_synthetic_d1_percent']:.2f} | "
                     f"{'-' if aloe is None else f'{aloe:.2f}'} | {run.get('fps', float('nan')):.2f} | {run.get('d1_percent', float('nan')):.2f} |")
    for row in v["refused"]:
        lines.append(f"| {short_name(row['provider'])} {row['precision']}: REFUSED | - | - | - | - | - | - | {row['refused_because']} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--out", type=Path, default=Path("artifacts"))
    parser.add_argument("--runs", type=int, default=5, help="timed runs per block")
    parser.add_argument("--rounds", type=int, default=9, help="rounds over all graphs (ratios are taken within a round)")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--eval-report", type=Path, default=Path("artifacts/eval-report.json"))
    parser.add_argument("--stream-bundle", type=Path, default=None, help="bundle for the recsm-run vs session.run figures")
    parser.add_argument("--video", type=Path, default=Path("artifacts/sample/stereo.mkv"))
    parser.add_argument("--video-gt", type=Path, default=Path("artifacts/sample/disp"), help="the video's ground truth (KITTI PNGs)")
    parser.add_argument("--variants-bundle", type=Path, default=None, help="bundle with precision variants: each timed in the rounds, and run end to end on --video")
    parser.add_argument("--memory-frames", type=int, default=1000)
    parser.add_argument("--skip-largest", action="store_true", help="leave out 768x2496")
    parser.add_argument("--compare", type=Path, action="append", default=[], metavar="CHECKPOINT",
                        help="another checkpoint (e.g. another preset) whose K=3 step is timed in the same rounds and scored on Aloe")
    args = parser.parse_args()
    if args.stream_bundle:  # before the hour of other benchmarks, not after
        from stream_throughput import check_length, read_all

        check_length(args.video, sum(1 for _ in read_all(args.video)))
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)  # StereoSGBM on the same cores as the graphs
    if args.checkpoint.is_file():
        model, weights = load_checkpoint(args.checkpoint), str(args.checkpoint)
    else:
        torch.manual_seed(0)
        model, weights = RecSM(RecSMConfig.preset("lite")).eval(), "random init (no checkpoint found; timing is the same)"
    results = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or 'cpu'}",
               "threads": args.threads, "rounds": args.rounds, "runs": args.runs, "created": time.strftime("%Y-%m-%d %H:%M"), "weights": weights,
               "preset": model.cfg.preset,
               "versions": {"torch": torch.__version__, "onnxruntime": ort.__version__}, "graphs": []}
    resolutions = RESOLUTIONS[:2] if args.skip_largest else RESOLUTIONS
    missing = [path for path in args.compare if not path.is_file()]
    if missing:
        parser.error(f"--compare {missing[0]}: no such checkpoint")
    with tempfile.TemporaryDirectory() as tmp:
        timers, rows = graph_timers(model, resolutions, Path(tmp), args.threads)
        sgbm_left = (np.random.default_rng(0).random((*MAIN, 3)) * 255).astype(np.uint8)
        matcher = sgbm_matcher(128)
        timers = {"matmul": matmul_timer(), "sgbm": lambda: sgbm_disparity(matcher, sgbm_left, sgbm_left), **timers}
        compare_timers, compare_rows, compared = compared_timers(args.compare, Path(tmp), args.threads)
        timers.update(compare_timers)
        variant_rows, refused = [], []
        if args.variants_bundle:
            extra, variant_rows, refused = variant_timers(args.variants_bundle, args.threads)
            timers.update(extra)
        with torch.no_grad():
            times = timed_rounds(timers, args.rounds, args.runs)
        k3_spec = step_spec(3)
        k3_feeds = as_feeds(k3_spec, example_inputs(k3_spec, *MAIN, seed=1))
        results["profile_k3"] = where_time_goes(Path(tmp) / f"{MAIN[0]}x{MAIN[1]}_{k3_spec.file}", k3_feeds, args.threads)
    floor_rounds = [matmul_gflops(t) for t in times["matmul"]]
    results["matmul_gflops"], results["matmul_gflops_rounds"] = float(np.median(floor_rounds)), floor_rounds
    for key, row in rows.items():
        row["ort_s"], row["ort_rounds_s"] = float(np.median(times[key])), times[key]
        if f"torch_{key}" in times:
            row["torch_s"], row["torch_rounds_s"] = float(np.median(times[f"torch_{key}"])), times[f"torch_{key}"]
        # Efficiency per round, against that round's floor: (FLOPs / rate) / time.
        row["efficiency"] = per_round([row["conv_matmul_gflop"] / rate for rate in floor_rounds], times[key])
    results["graphs"] = [row for key, row in rows.items() if not key.startswith("reference_")]
    results["full_range_references"] = {row["name"]: row for key, row in rows.items() if key.startswith("reference_")}
    main_key = lambda f: f"{MAIN[0]}x{MAIN[1]}_{f}"
    k3 = times[main_key("recsm_k3.onnx")]
    results["ratios"] = {
        "torch_over_ort": {f: per_round(times[f"torch_{main_key(f)}"], times[main_key(f)])
                           for f in ("init.onnx", "recsm_k1.onnx", "recsm_k2.onnx", "recsm_k3.onnx")},
        "k3_over_k1": per_round(k3, times[main_key("recsm_k1.onnx")]),
        "reference_over_k3": {rows[f"reference_{i}"]["name"]: per_round(times[f"reference_{i}"], k3) for i in range(len(REFERENCES))},
    }
    if not args.skip_largest:
        results["ratios"]["k3_768x2496_over_384x1248"] = per_round(times["768x2496_recsm_k3.onnx"], k3)
    results["sgbm"] = {"s": float(np.median(times["sgbm"])), "rounds_s": times["sgbm"]}
    results["ratios"]["sgbm_over_k3"] = per_round(times["sgbm"], k3)
    if args.variants_bundle:
        for row in variant_rows:
            row["s"], row["rounds_s"] = float(np.median(times[row["key"]])), times[row["key"]]
            row["sgbm_over_step"] = per_round(times["sgbm"], times[row["key"]])
            row["cpu_fp32_over_step"] = per_round(k3, times[row["key"]])
        results["variants"] = {"bundle": str(args.variants_bundle), "margin_points": 0.3, "rows": variant_rows, "refused": refused,
                               "end_to_end": end_to_end(args.variants_bundle, args.video, args.video_gt if args.video_gt.is_dir() else None,
                                                        args.threads, variant_rows)}
    if args.compare:
        for key, row in compare_rows.items():
            row["ort_s"], row["ort_rounds_s"] = float(np.median(times[key])), times[key]
            row["sgbm_over_step"], row["main_k3_over_step"] = per_round(times["sgbm"], times[key]), per_round(k3, times[key])
        scores = aloe_scores({"main": model, **compared})
        results["speed_accuracy"] = {"rows": list(compare_rows.values()),
                                     "aloe_d1_percent": None if scores is None else {
                                         "main": scores["main"], "sgbm": scores["sgbm"],
                                         **{row["checkpoint"]: scores[key] for key, row in compare_rows.items()}}}
    results["accuracy"] = {}
    if args.eval_report.is_file():
        summary = json.loads(args.eval_report.read_text())["summary"]
        results["accuracy"] = {name: f"{100 * row['d1']:.2f} %" for name, row in summary.items()}
    if args.stream_bundle:
        results["stream"] = stream_figures(args.stream_bundle, args.video, args.threads, args.memory_frames, args.rounds)
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown(results)
    (args.out / "benchmarks.md").write_text(text)
    (args.out / "benchmarks.json").write_text(json_text(results, indent=1))
    # benchmarks.png is the speed/accuracy chart of the validated sessions: benchmarks/variants_chart.py.
    if args.compare:
        speed_accuracy_plot(speed_accuracy_points(results), args.out / "benchmarks-speed-accuracy.png")
    print(text)


if __name__ == "__main__":
    main()
