"""The chart a user decides by: each validated session of a bundle (provider x precision variant), its K step time
at the bundle's size against its closed-loop D1 on the real Aloe clip (the accuracy gate's figure in the manifest),
StereoSGBM's point beside them, all timed in the same interleaved rounds on the same frames. Not a test:

    python benchmarks/variants_chart.py BUNDLE [--k 3] [--rounds 7] [--out artifacts]

Writes OUT/benchmarks.png and OUT/variants.md (the table, the CPU named, the ratios per round). SGBM's D1 is the Aloe
protocol's (holes count as errors, `recsm-eval`'s figure) and its own D1 on the pixels it keeps beside it.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import cpu_name  # noqa: E402
from run import speed_accuracy_plot  # noqa: E402  (the chart's drawing, shared with run.py's --compare)

from recsm.data.aloe import aloe_clip, find_aloe  # noqa: E402
from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width  # noqa: E402
from recsm_export.files.staging import write_file_atomically  # noqa: E402
from recsm_export.metrics import stereo as metrics  # noqa: E402
from recsm_export.runtime import FrameGeometry, load_manifest  # noqa: E402
from recsm_export.runtime.providers import SessionSettings, short_name  # noqa: E402
from recsm_export.runtime.sessions import create_session  # noqa: E402




def block_ms(run, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        times.append(1e3 * (time.perf_counter() - started))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bundle", type=Path)
    parser.add_argument("--k", type=int, default=None)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("artifacts"))
    args = parser.parse_args()
    manifest = load_manifest(args.bundle)
    k = args.k or max(manifest.step_graphs)
    step_name = manifest.step_graphs[k]
    graph = manifest.graphs[step_name]
    _, _, gh, gw = graph.inputs[0].shape
    clip = aloe_clip(find_aloe(None))
    geometry = FrameGeometry(graph.inputs[0].shape, manifest.input.padding_multiple)
    placement = geometry.place(*clip.left.shape[1:3])
    left, right = geometry.image_to_graph(clip.left[5], placement), geometry.image_to_graph(clip.right[5], placement)
    feeds = {"left": left, "right": right, "prev_disp": np.full((1, 1, gh, gw), 20.0, np.float32)}
    runs, rows = {}, {}
    for session in manifest.sessions:
        name = f"{short_name(session.provider)} {session.precision}"
        path = args.bundle / session.files.get(step_name, graph.file)
        onnx = create_session(path, SessionSettings(session.provider, session.hint or session.precision, args.threads))
        runs[name] = lambda onnx=onnx: onnx.run(None, feeds)
        accuracy = session.accuracy.get(graph.file, {})
        rows[name] = {"aloe_d1": accuracy.get("aloe_d1_percent"), "runtime": session.runtime}
    # StereoSGBM on the bundle-sized frame (the bundle's width fixes its disparity range as recsm-eval runs it).
    sgbm_left = np.ascontiguousarray(left[0].transpose(1, 2, 0).astype(np.uint8))
    sgbm_right = np.ascontiguousarray(right[0].transpose(1, 2, 0).astype(np.uint8))
    matcher = sgbm_for_width(gw)
    runs["StereoSGBM"] = lambda: sgbm_disparity(matcher, sgbm_left, sgbm_right)
    aloe_matcher = sgbm_for_width(clip.left.shape[2])
    sgbm_predictions = [sgbm_disparity(aloe_matcher, l, r) for l, r in zip(clip.left, clip.right)]
    holes_d1 = 100 * float(np.mean([metrics.d1(p, clip.disparity[t], clip.valid[t]) for t, p in enumerate(sgbm_predictions)]))
    kept_d1 = 100 * float(np.mean([metrics.d1(p, clip.disparity[t], clip.valid[t] & (p > 0)) for t, p in enumerate(sgbm_predictions)]))
    rows["StereoSGBM"] = {"aloe_d1": holes_d1, "runtime": "OpenCV"}
    for run in runs.values():  # warm-up
        run()
    times = {name: [] for name in runs}
    for index in range(args.rounds):
        order = list(runs) if index % 2 == 0 else list(reversed(runs))
        for name in order:
            times[name].append(block_ms(runs[name], args.repeats))
        print(f"round {index + 1}/{args.rounds}: " + ", ".join(f"{n} {t[-1]:.0f} ms" for n, t in times.items()), flush=True)
    reference = "CPU fp32"
    lines = [f"# Speed against real-video accuracy: K={k} step at {gh}x{gw}", "",
             f"{cpu_name()}, {args.threads} threads, {args.rounds} interleaved rounds of {args.repeats} runs (median per round); "
             f"ratios taken within each round. Aloe D1: the manifest's accuracy gate (closed loop, 30 frames, holes count). "
             "`python benchmarks/variants_chart.py BUNDLE`, BUNDLE from `recsm-export --k 3 --providers openvino,cpu "
             "--precision fp32,bf16`.", "",
             f"| session | runtime | ms (median) | / {reference} (median, range) | Aloe D1 % |", "|---|---|---:|---:|---:|"]
    points = []
    for name, series in times.items():
        ratios = [a / b for a, b in zip(series, times[reference])] if reference in times else [float("nan")]
        d1 = rows[name]["aloe_d1"]
        lines.append(f"| {name} | {rows[name]['runtime']} | {statistics.median(series):.1f} | {statistics.median(ratios):.3f} "
                     f"({min(ratios):.3f}-{max(ratios):.3f}) | {'-' if d1 is None else f'{d1:.2f}'} |")
        points.append((name, statistics.median(series), d1))
    lines += ["", f"StereoSGBM's D1 on the pixels it keeps: {kept_d1:.2f} % (holes counted: {holes_d1:.2f} %).", ""]
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    write_file_atomically(args.out / "variants.md", text.encode())
    speed_accuracy_plot(points, args.out / "benchmarks.png",
                        title=f"K={k} step at {gh}x{gw} against Aloe D1: {cpu_name()}, {args.threads} threads")
    print(f"written {args.out / 'benchmarks.png'}")


if __name__ == "__main__":
    main()
