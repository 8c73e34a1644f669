"""End-to-end recsm-run frames/s beside a bare loop of session.run on the same bundle and frames,
and the resident memory of one StreamRunner stream after 50 and after N frames. Not a test:

    python benchmarks/stream_throughput.py bundle/ [--video artifacts/sample/stereo.mkv] [--memory-frames 1000]

The bare loop feeds the step graph pre-padded frames and its own previous output, with nothing
else (no decoding, no consistency check, no writing): the ceiling recsm-run is measured against.
Beside it, the CPU time per frame of the work recsm-run adds on other threads (decoding the source,
writing each disparity as a KITTI PNG), as a share of the cores at the bare loop's rate: on a
machine whose cores the model already fills, that share is what recsm-run cannot hide. And the
runner's own work per frame on the stepping thread, which adds to every frame's time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)
from recsm_export.files.disparity_io import write_kitti_png
from recsm_export.runtime import FrameGeometry, GraphOutputs, Manifest, StreamRunner, load_manifest, photometric_error
from recsm_export.runtime.providers import SessionSettings, canonical, create_session
from recsm_export.stream.job import RunOptions, run_stream
from recsm_export.stream.sources import open_source


def rss_mb() -> float:
    """Current resident set size (Linux /proc), in MB."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 1e6


def bare_loop(bundle: Path, manifest: Manifest, frames: list, k: int, threads: int, provider: str = "cpu") -> float:
    graph = manifest.graphs[f"recsm_k{k}"]
    _, _, gh, gw = graph.inputs[0].shape
    settings = SessionSettings(canonical(provider), threads=threads)
    step = create_session(bundle / graph.file, settings)
    init = create_session(bundle / manifest.keyframe_graph.file, settings)

    def prepare(image):
        h, w = image.shape[:2]
        return FrameGeometry.image_to_graph(image, (h, w, gh, gw))

    feeds = [(prepare(l), prepare(r)) for l, r in frames]
    started = time.perf_counter()  # like recsm-run's clock: the keyframe graph on frame 0, then steps
    names = [o.name for o in step.get_outputs()]
    state = GraphOutputs.of(names, init.run(None, {"left": feeds[0][0], "right": feeds[0][1]})).state
    for left, right in feeds[1:]:
        state = GraphOutputs.of(names, step.run(None, {"left": left, "right": right, "prev_disp": state})).state
    return len(feeds) / (time.perf_counter() - started)


# recsm-run's modes measured against the bare loop: the RunOptions each sets.
MODES = {"--no-png": {"write_png": False}, "PNGs (default)": {}, "--no-png --resume-every 1": {"write_png": False, "resume_every": 1}}


def end_to_end(bundle: Path, video: Path, k: int, threads: int, provider: str = "cpu", **options) -> tuple[float, int]:
    runner = StreamRunner.open(bundle, k=k, providers=[provider], threads=threads)
    with tempfile.TemporaryDirectory() as tmp:
        result = run_stream(runner, open_source(video), RunOptions(out=Path(tmp) / "out", **options))
    return result.fps, result.frames


def paired_throughput(bundle: Path, manifest: Manifest, video: Path, frames: list, k: int, threads: int, pairs: int,
                      options: dict | None = None, provider: str = "cpu") -> dict:
    """recsm-run and the bare loop alternately, `pairs` times: the sample clip is a few seconds long and
    this machine's speed drifts, so the ratio is taken within each pair and reported as the median."""
    e2e, bare = [], []
    for _ in range(pairs):
        e2e.append(end_to_end(bundle, video, k, threads, provider, **(options or {}))[0])
        bare.append(bare_loop(bundle, manifest, frames, k, threads, provider))
    ratios = [a / b for a, b in zip(e2e, bare)]
    return {"recsm_run_fps": float(np.median(e2e)), "bare_fps": float(np.median(bare)), "ratio": float(np.median(ratios)),
            "ratio_min": min(ratios), "ratio_max": max(ratios), "pairs": pairs}


def io_cpu_ms(bundle: Path, video: Path, frames: list, k: int, threads: int) -> dict:
    """CPU milliseconds per frame, all threads counted, of decoding `video` and of writing the
    model's disparities for its frames as KITTI PNGs (recsm-run's reader and writer work)."""
    started = time.process_time()
    decoded = sum(1 for _ in open_source(video))  # every record decoded (and converted to RGB), as the reader does
    decode_ms = 1e3 * (time.process_time() - started) / decoded
    runner = StreamRunner.open(bundle, k=k, providers=["CPUExecutionProvider"], threads=threads)
    disparities = [runner.step(left, right) for left, right in frames]
    with tempfile.TemporaryDirectory() as tmp:
        started = time.process_time()
        for index, disparity in enumerate(disparities):
            write_kitti_png(Path(tmp) / f"{index:06d}.png", disparity)
        write_ms = 1e3 * (time.process_time() - started) / len(disparities)
    return {"decode_cpu_ms": decode_ms, "png_cpu_ms": write_ms}


def runner_ms(manifest: Manifest, frames: list, k: int, rounds: int = 3) -> float:
    """Milliseconds per frame of what StreamRunner.step does on its own thread besides session.run: both
    views into the graph's layout, the lost-track check and cutting the output out (the best of `rounds`)."""
    graph = manifest.graphs[f"recsm_k{k}"]
    geometry = FrameGeometry(graph.inputs[0].shape, manifest.input.padding_multiple)
    best = float("inf")
    for _ in range(rounds):
        started = time.perf_counter()
        for left, right in frames:
            h, w = left.shape[:2]
            placement = geometry.place(h, w)
            left_g, right_g = geometry.image_to_graph(left, placement), geometry.image_to_graph(right, placement)
            disparity = np.zeros((1, 1) + left_g.shape[2:], np.float32)
            photometric_error(left_g, right_g, disparity)
            geometry.disparity_from_graph(disparity, placement, h, w)
        best = min(best, 1e3 * (time.perf_counter() - started) / len(frames))
    return best


def io_bound(io: dict, bare_fps: float, cores: int, png: bool = True) -> dict:
    """The reader's and writer's CPU per frame as a share of what the cores offer per bare-loop frame,
    and the ratio recsm-run / bare loop that leaves if the model's threads keep every core busy
    (a frame then needs the bare loop's time plus that share of it)."""
    share = (io["decode_cpu_ms"] + (io["png_cpu_ms"] if png else 0.0)) / (cores * 1e3 / bare_fps)
    return {"io_share_of_cores": share, "ratio_ceiling": 1 / (1 + share)}


def memory_growth(bundle: Path, frames: list, k: int, total: int, threads: int) -> tuple[float, float]:
    runner = StreamRunner.open(bundle, k=k, providers=["CPUExecutionProvider"], threads=threads)
    at_50 = None
    for i in range(total):
        left, right = frames[i % len(frames)]
        runner.step(left, right)
        if i + 1 == 50:
            at_50 = rss_mb()
    return at_50, rss_mb()




def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bundle", type=Path)
    parser.add_argument("--video", type=Path, default=Path("artifacts/sample/stereo.mkv"))
    parser.add_argument("--k", type=int, default=None)
    parser.add_argument("--memory-frames", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--pairs", type=int, default=5, help="recsm-run / bare loop pairs per mode (ratio taken within each)")
    parser.add_argument("--provider", default="cpu", help="the provider both run on (cpu, cuda, tensorrt, openvino)")
    args = parser.parse_args()
    manifest = load_manifest(args.bundle)
    k = args.k or max(manifest.step_graphs)
    frames = [(record.left, record.right) for record in open_source(args.video)]
    io = io_cpu_ms(args.bundle, args.video, frames, k, args.threads)
    cores = args.threads or os.cpu_count() or 1
    modes = {}
    for name, options in MODES.items():
        throughput = paired_throughput(args.bundle, manifest, args.video, frames, k, args.threads, args.pairs, options, args.provider)
        bound = io_bound(io, throughput["bare_fps"], cores, png=options.get("write_png", True))
        modes[name] = {**throughput, **bound, "of_ceiling": throughput["ratio"] / bound["ratio_ceiling"]}
    own_ms = runner_ms(manifest, frames, k)
    bare_fps = modes["--no-png"]["bare_fps"]
    at_50, at_n = memory_growth(args.bundle, frames, k, args.memory_frames, args.threads)
    h, w = frames[0][0].shape[:2]
    result = {
        "bundle": str(args.bundle), "video": str(args.video), "frames": len(frames), "frame_size": [h, w], "k": k, "cpu": cpu_name(),
        "cores": cores, "modes": modes, **io, "runner_ms": own_ms, "runner_share_of_bare_frame": own_ms * bare_fps / 1e3,
        "rss_mb_after_50": at_50, f"rss_mb_after_{args.memory_frames}": at_n, "rss_growth_mb": at_n - at_50,
    }
    print(f"recsm-run against a bare session.run loop: {cpu_name()}, {cores} cores, K={k}, {len(frames)} frames of {h}x{w} "
          f"({args.video}), {args.pairs} pairs per mode, the ratio taken within each pair.\n")
    print("| mode | recsm-run frames/s | bare loop frames/s | ratio (range) | ceiling 1 / (1 + share) | ratio / ceiling |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, m in modes.items():
        print(f"| {name} | {m['recsm_run_fps']:.3f} | {m['bare_fps']:.3f} | {m['ratio']:.3f} ({m['ratio_min']:.3f}-{m['ratio_max']:.3f}) "
              f"| {m['ratio_ceiling']:.3f} | {m['of_ceiling']:.3f} |")
    print("\n| measure | value |\n|---|---:|")
    print(f"| decoding the source, CPU ms per frame | {io['decode_cpu_ms']:.1f} |")
    print(f"| writing the KITTI PNG, CPU ms per frame | {io['png_cpu_ms']:.1f} |")
    print(f"| the runner's own work besides session.run (both views into the graph's layout, lost-track check, output), "
          f"ms per frame, and as a share of a bare-loop frame | {own_ms:.1f} ({100 * own_ms * bare_fps / 1e3:.0f} %) |")
    print(f"| RSS after 50 frames, MB | {at_50:.1f} |")
    print(f"| RSS after {args.memory_frames} frames, MB | {at_n:.1f} |")
    print(f"| growth, MB (must be < 5) | {at_n - at_50:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
