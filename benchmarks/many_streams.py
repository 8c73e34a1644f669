"""Many streams on Ray against single-stream recsm-run, on the same sources and total frames. Not a test:

    python benchmarks/many_streams.py BUNDLE [--video artifacts/sample/stereo.mkv] [--streams 4] [--rounds 2]

Each round times, back to back: the sources one after another through `run_stream` in this
process (what a loop of single-stream recsm-run does, without its start-up), the sources split
between two plain processes (how the machine itself scales to two streams at once), then the job
with 1 and with 2 Ray workers (`run_many`, Ray start and stop included, each worker given cores/workers
threads). Ratios are taken within a round, on the frames/s after start-up (Ray up and the workers'
sessions created, reported apart). Ray's per-stream overhead is the 1-worker job's time after
start-up minus the single-stream time after opening its runner, over the streams.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from recsm_export.files.json_text import json_text
from recsm_export.fleet.driver import ManyStreamsRequest, run_many
from recsm_export.fleet.source_list import read_sources
from recsm_export.runtime.runner import StreamRunner
from recsm_export.stream.job import RunOptions, run_stream
from recsm_export.stream.source_spec import open_source


def single_streams(bundle: Path, specs, out: Path, threads: int) -> tuple[float, int, float]:
    started, frames = time.perf_counter(), 0
    runner = StreamRunner.open(bundle, threads=threads)
    startup = time.perf_counter() - started
    for spec in specs:
        runner.new_stream()
        frames += run_stream(runner, open_source(spec), RunOptions(out=out / spec.name)).frames
    return time.perf_counter() - started, frames, startup


def two_processes(bundle: Path, specs, out: Path, threads: int) -> tuple[float, int, float]:
    """The streams split between two plain processes, no Ray: how this machine itself scales with
    two streams at once, against which Ray's 2 workers are judged."""
    halves = [specs[0::2], specs[1::2]]
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        parts = list(pool.map(single_streams, [bundle] * 2, halves, [out / "a", out / "b"], [threads] * 2))
    return max(p[0] for p in parts), sum(p[1] for p in parts), max(p[2] for p in parts)


def many(bundle: Path, specs, out: Path, workers: int) -> tuple[float, int, float]:
    started = time.perf_counter()
    result = run_many(ManyStreamsRequest(bundle, specs, out, workers=workers), log=lambda m: None)
    if result.exit_code:
        raise SystemExit(f"the {workers}-worker job failed: {result.failed}")
    return time.perf_counter() - started, result.frames_computed, result.startup_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bundle", type=Path)
    parser.add_argument("--video", type=Path, default=Path("artifacts/sample/stereo.mkv"))
    parser.add_argument("--streams", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        sources = scratch / "sources"
        sources.mkdir()
        for index in range(args.streams):
            os.symlink(args.video.absolute(), sources / f"stream{index}{args.video.suffix}")
        specs = read_sources(sources)
        for round_index in range(args.rounds):
            row = {}
            for name, job in (("single", lambda out: single_streams(args.bundle, specs, out, cores)),
                              ("two_processes", lambda out: two_processes(args.bundle, specs, out, max(1, cores // 2))),
                              ("ray_1", lambda out: many(args.bundle, specs, out, 1)),
                              ("ray_2", lambda out: many(args.bundle, specs, out, 2))):
                out = scratch / f"{name}-{round_index}"
                seconds, frames, startup = job(out)
                row[name] = {"seconds": seconds, "frames": frames, "fps": frames / seconds, "startup_s": startup,
                             "steady_fps": frames / (seconds - startup)}
                shutil.rmtree(out)
            # Per stream, beyond start-up: what going through Ray costs each stream (dispatch, staging, checksum).
            steady = lambda r: r["seconds"] - r["startup_s"]
            row["ray_overhead_ms_per_stream"] = 1000 * (steady(row["ray_1"]) - steady(row["single"])) / args.streams
            row["ray_2_over_ray_1"] = row["ray_2"]["steady_fps"] / row["ray_1"]["steady_fps"]
            row["ray_2_over_single"] = row["ray_2"]["steady_fps"] / row["single"]["steady_fps"]
            row["ray_2_over_two_processes"] = row["ray_2"]["steady_fps"] / row["two_processes"]["steady_fps"]
            rows.append(row)
    print(f"{args.streams} streams of {args.video} ({rows[0]['single']['frames']} frames in all), {cores} cores, {args.bundle}")
    print("fps after start-up (in brackets: start-up s, then fps over the whole job, start-up included)")
    print("| round | single stream | 2 plain processes | Ray 1 worker | Ray 2 workers | 2 / 1 workers | 2 workers / single | "
          "2 workers / 2 processes | Ray ms/stream beyond start-up |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    cell = lambda r: f"{r['steady_fps']:.1f} ({r['startup_s']:.1f} s, {r['fps']:.1f})"
    for index, row in enumerate(rows):
        print(f"| {index} | {cell(row['single'])} | {cell(row['two_processes'])} | {cell(row['ray_1'])} | {cell(row['ray_2'])} | "
              f"{row['ray_2_over_ray_1']:.2f} | {row['ray_2_over_single']:.2f} | {row['ray_2_over_two_processes']:.2f} | "
              f"{row['ray_overhead_ms_per_stream']:.0f} |")
    medians = {key: float(np.median([r[key] for r in rows])) for key in ("ray_2_over_ray_1", "ray_2_over_single", "ray_2_over_two_processes",
                                                                     "ray_overhead_ms_per_stream")}
    print(f"medians: {medians}")
    if args.json:
        args.json.write_text(json_text({"streams": args.streams, "video": str(args.video), "cores": cores, "rounds": rows,
                                         "medians": medians}, indent=1))


if __name__ == "__main__":
    main()
