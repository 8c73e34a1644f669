"""End-to-end recsm-run frames/s beside a bare loop of session.run on the same bundle and frames,
and the resident memory of one StreamRunner stream after 50 and after N frames, in a process of its own. Not a test:

    python benchmarks/stream_throughput.py bundle/ [--video artifacts/sample/stereo.mkv] [--memory-frames 1000]

The bare loop feeds the step graph pre-padded frames and its own previous output, with nothing
else (no decoding, no consistency check, no writing): the ceiling recsm-run is measured against.
Beside it, in each pair, the CPU time per frame of the work recsm-run adds on other threads (decoding the source,
writing each disparity as a KITTI PNG at the mode's zlib level), as a share of the cores at the bare loop's rate: on
a machine whose cores the model already fills, that share is what recsm-run cannot hide. Each run is read at two
lengths (its first WARM_UP frames and all but the last TAIL), so start-up (sessions, the first decode, queues
filling) cancels, and so do the last frames, which step with no decoding beside them. And the runner's own work per frame on the stepping thread, which adds to every frame's time.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)
from recsm_export.files.json_text import json_text
from recsm_export.files.disparity_io import write_kitti_png
from recsm_export.runtime import FrameGeometry, GraphOutputs, Manifest, StreamRunner, load_manifest, photometric_error
from recsm_export.runtime.providers import SessionSettings, canonical
from recsm_export.runtime.sessions import create_session
from recsm_export.stream.job import RunOptions, run_stream
from recsm_export.stream.output_options import OutputOptions
from recsm_export.stream.source_spec import SourceSpec, open_source


def portable(path) -> str:
    """A path as a report may name it: relative to the repository when inside it, else its name alone (a report names
    no machine's folders)."""
    path = Path(path).resolve()
    root = Path(__file__).resolve().parents[1]
    return str(path.relative_to(root)) if root in path.parents else path.name


def read_all(video):
    """Every record of the video, its source opened for the reading and closed after."""
    with open_source(SourceSpec(video=str(video))) as source:
        yield from source


def rss_mb() -> float:
    """Current resident set size (Linux /proc), in MB."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 1e6


def bare_loop(bundle: Path, manifest: Manifest, frames: list, k: int, threads: int, provider: str = "cpu") -> list[float]:
    """When each frame of a bare loop over `frames` was done (perf_counter): the keyframe graph on the first, then
    steps fed their own output."""
    graph = manifest.graphs[f"recsm_k{k}"]
    _, _, gh, gw = graph.inputs[0].shape
    settings = SessionSettings(canonical(provider), threads=threads)
    step = create_session(bundle / graph.file, settings)
    init = create_session(bundle / manifest.keyframe_graph.file, settings)

    def prepare(image):
        h, w = image.shape[:2]
        return FrameGeometry.image_to_graph(image, (h, w, gh, gw))

    feeds = [(prepare(l), prepare(r)) for l, r in frames]
    names = [o.name for o in step.get_outputs()]
    state = GraphOutputs.of(names, init.run(None, {"left": feeds[0][0], "right": feeds[0][1]})).state
    done = [time.perf_counter()]  # like recsm-run's: the keyframe graph on frame 0, then steps
    for left, right in feeds[1:]:
        state = GraphOutputs.of(names, step.run(None, {"left": left, "right": right, "prev_disp": state})).state
        done.append(time.perf_counter())
    return done


# recsm-run's modes measured against the bare loop: the RunOptions each sets.
MODES = {"--no-png": {"write_png": False}, "PNGs (default)": {}, "--png-compression 1": {"png_compression": 1},
         "--no-png --resume-every 1": {"write_png": False, "resume_every": 1}}
DEFAULT_LEVEL = OutputOptions.png_compression


def end_to_end(bundle: Path, video: Path, k: int, threads: int, provider: str = "cpu", **options) -> list[float]:
    """When recsm-run's job had stepped each frame of `video` (perf_counter), its outputs written as it runs."""
    runner = StreamRunner.open(bundle, k=k, providers=[provider], threads=threads)
    done = []
    with tempfile.TemporaryDirectory() as tmp:
        result = run_stream(runner, open_source(SourceSpec(video=str(video))), RunOptions(out=Path(tmp) / "out", **options),
                            progress=lambda frames, fps: done.append(time.perf_counter()))
    if result.problems:
        raise SystemExit(f"{video}: {'; '.join(result.problems)}")
    return done


WARM_UP = 8  # frames a rate leaves out at the start: the sessions' first runs, the first decode, the queues filling
# ... and at the end: the reader decodes this far ahead (its queue and the frame it waits to put), so the last
# frames step with no decoding beside them
TAIL = RunOptions.queue_size + 1
MIN_FRAMES = WARM_UP + TAIL + 8  # at least 8 frames in the window


def check_length(video: Path, frames: int) -> None:
    if frames < MIN_FRAMES:
        raise SystemExit(f"{video}: {frames} frames; the benchmark needs at least {MIN_FRAMES}")


def steady_fps(done: list[float], tail: int = TAIL) -> float:
    """Frames per second with start-up and the end cancelled: the frames between WARM_UP and len - tail over their
    time (one run read at two lengths), where the reader decodes one frame for each frame stepped. The times are when
    frames were stepped: the writer's work on them may finish up to a queue later (on a GPU, where a step can be
    faster than the writer, its queue then fills and the steps wait for it, which the times show). A stream with no
    reader ahead of it (a live node's arrivals) has no tail to cancel: tail=0."""
    last = len(done) - tail
    if last - WARM_UP < 4:
        raise SystemExit(f"{len(done)} frames: too few for a rate over frames {WARM_UP + 1}..{last}")
    return (last - WARM_UP) / (done[last - 1] - done[WARM_UP - 1])


def png_level(options: dict) -> int | None:
    """The zlib level a mode writes its PNGs at; None: no PNGs."""
    return options.get("png_compression", DEFAULT_LEVEL) if options.get("write_png", True) else None


def io_cpu_ms(video: Path, disparities: list, levels: set[int]) -> dict:
    """CPU milliseconds per frame, all threads counted, of decoding `video` and of writing the model's disparities
    for its frames as KITTI PNGs at each zlib level (recsm-run's reader and writer work)."""
    started = time.process_time()
    decoded = sum(1 for _ in read_all(video))  # every record decoded (and converted to RGB), as the reader does
    decode_ms = 1e3 * (time.process_time() - started) / decoded
    write_ms = {}
    for level in sorted(levels):
        with tempfile.TemporaryDirectory() as tmp:
            started = time.process_time()
            for index, disparity in enumerate(disparities):
                write_kitti_png(Path(tmp) / f"{index:06d}.png", disparity, compression=level)
            write_ms[level] = 1e3 * (time.process_time() - started) / len(disparities)
    return {"decode_cpu_ms": decode_ms, "png_cpu_ms": write_ms}


def io_bound(io: dict, bare_fps: float, cores: int, level: int | None) -> dict:
    """The reader's and writer's CPU per frame (PNGs at `level`, None: none) as a share of what the cores offer per
    bare-loop frame, and the ratio recsm-run / bare loop that leaves if the model's threads keep every core busy
    (a frame then needs the bare loop's time plus that share of it)."""
    share = (io["decode_cpu_ms"] + (io["png_cpu_ms"][level] if level is not None else 0.0)) / (cores * 1e3 / bare_fps)
    return {"io_share_of_cores": share, "ratio_ceiling": 1 / (1 + share)}


def paired_throughput(bundle: Path, manifest: Manifest, video: Path, frames: list, disparities: list, k: int,
                      threads: int, cores: int, pairs: int, options: dict, provider: str = "cpu") -> dict:
    """recsm-run and the bare loop alternately, `pairs` times, each rate with start-up cancelled (steady_fps), and in
    each pair the decoding and PNG CPU time that sets its ceiling: this machine's speed drifts, so every ratio is
    taken within its pair and reported as the median over pairs (beside the ratio of the best rates)."""
    check_length(video, len(frames))
    level = png_level(options)
    rows = []
    for _ in range(pairs):
        stepped = end_to_end(bundle, video, k, threads, provider, **options)
        assert len(stepped) == len(frames), (len(stepped), len(frames))
        e2e = steady_fps(stepped)
        bare = steady_fps(bare_loop(bundle, manifest, frames, k, threads, provider))
        io = io_cpu_ms(video, disparities, {level} - {None})
        bound = io_bound(io, bare, cores, level)
        rows.append({"recsm_run_fps": e2e, "bare_fps": bare, "ratio": e2e / bare, **bound,
                     "of_ceiling": e2e / bare / bound["ratio_ceiling"], "decode_cpu_ms": io["decode_cpu_ms"],
                     "png_cpu_ms": io["png_cpu_ms"].get(level, 0.0)})
    summary = {key: float(np.median([row[key] for row in rows])) for key in rows[0]}
    for key in ("ratio", "of_ceiling"):
        summary[f"{key}_min"], summary[f"{key}_max"] = min(r[key] for r in rows), max(r[key] for r in rows)
    best = max(r["recsm_run_fps"] for r in rows) / max(r["bare_fps"] for r in rows)
    summary.update(best_ratio=best, best_of_ceiling=best / summary["ratio_ceiling"])
    return {**summary, "pairs": pairs, "rows": rows}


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


def model_disparities(bundle: Path, frames: list, k: int, threads: int, provider: str = "cpu") -> list:
    """The disparities recsm-run writes for `frames` (its runner freed afterwards, before memory is measured)."""
    runner = StreamRunner.open(bundle, k=k, providers=[provider], threads=threads)
    return [runner.step(left, right) for left, right in frames]


def stream_memory(bundle: Path, video: Path, k: int, total: int, threads: int) -> tuple[float, float]:
    """This process's RSS (MB) after 50 and after `total` steps of one StreamRunner over the video's frames (repeated)."""
    frames = [(record.left, record.right) for record in read_all(video)]
    runner = StreamRunner.open(bundle, k=k, providers=["CPUExecutionProvider"], threads=threads)
    at_50 = None
    for i in range(total):
        left, right = frames[i % len(frames)]
        runner.step(left, right)
        if i + 1 == 50:
            at_50 = rss_mb()
    return at_50, rss_mb()


def memory_growth(bundle: Path, video: Path, k: int, total: int, threads: int) -> tuple[float, float]:
    """`stream_memory` in a fresh process: one stream's memory. In the benchmark's own process the runs before it leave
    memory freed but kept by the allocator (400-460 MB at 384x1248 after the paired runs, no session or runner alive,
    given back by malloc_trim), which read as the stream's: 722-890 MB after 50 frames where a fresh process has 680,
    a different amount each run of the same code."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(stream_memory, bundle, video, k, total, threads).result()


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
    frames = [(record.left, record.right) for record in read_all(args.video)]
    cores = args.threads or os.cpu_count() or 1
    check_length(args.video, len(frames))
    disparities = model_disparities(args.bundle, frames, k, args.threads, args.provider)  # what the PNG writer encodes
    modes = {name: paired_throughput(args.bundle, manifest, args.video, frames, disparities, k, args.threads, cores,
                                     args.pairs, options, args.provider) for name, options in MODES.items()}
    own_ms = runner_ms(manifest, frames, k)
    bare_fps = modes["--no-png"]["bare_fps"]
    at_50, at_n = memory_growth(args.bundle, args.video, k, args.memory_frames, args.threads)
    h, w = frames[0][0].shape[:2]
    result = {
        "bundle": portable(args.bundle), "video": portable(args.video), "frames": len(frames), "frame_size": [h, w], "k": k, "cpu": cpu_name(),
        "cores": cores, "provider": args.provider, "modes": modes, "runner_ms": own_ms, "runner_share_of_bare_frame": own_ms * bare_fps / 1e3,
        "rss_mb_after_50": at_50, f"rss_mb_after_{args.memory_frames}": at_n, "rss_growth_mb": at_n - at_50,
    }
    print(f"recsm-run against a bare session.run loop: {cpu_name()}, {cores} cores, {args.provider} provider, K={k}, "
          f"{len(frames)} frames of {h}x{w} ({portable(args.video)}): frames/s over frames {WARM_UP + 1}-{len(frames) - TAIL} of each "
          f"run (start-up and the reader's lead cancelled), {args.pairs} pairs per mode; ratio, ceiling and their quotient taken within each pair, "
          f"median (range), and the best recsm-run rate over the best bare one.\n")
    print("| mode | recsm-run frames/s | bare loop frames/s | ratio (range) | decoding + PNG, CPU ms a frame | ceiling 1 / (1 + share) "
          "| ratio / ceiling (range) | best / best, over the ceiling |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, m in modes.items():
        print(f"| {name} | {m['recsm_run_fps']:.3f} | {m['bare_fps']:.3f} | {m['ratio']:.3f} ({m['ratio_min']:.3f}-{m['ratio_max']:.3f}) "
              f"| {m['decode_cpu_ms']:.1f} + {m['png_cpu_ms']:.1f} | {m['ratio_ceiling']:.3f} "
              f"| {m['of_ceiling']:.3f} ({m['of_ceiling_min']:.3f}-{m['of_ceiling_max']:.3f}) | {m['best_of_ceiling']:.3f} |")
    print("\n| measure | value |\n|---|---:|")
    print(f"| the runner's own work besides session.run (both views into the graph's layout, lost-track check, output), "
          f"ms per frame, and as a share of a bare-loop frame | {own_ms:.1f} ({100 * own_ms * bare_fps / 1e3:.0f} %) |")
    print(f"| RSS after 50 frames, MB | {at_50:.1f} |")
    print(f"| RSS after {args.memory_frames} frames, MB | {at_n:.1f} |")
    print(f"| growth, MB (must be < 5) | {at_n - at_50:.2f} |")
    if args.json:
        args.json.write_text(json_text(result, indent=1))


if __name__ == "__main__":
    main()
