"""Many streams on Ray against single-stream recsm-run, on the same sources and total frames. Not a test:

    python benchmarks/many_streams.py BUNDLE [--video artifacts/sample/stereo.mkv] [--streams 4] [--rounds 2]

Each round times, back to back: the sources one after another through `run_stream` in this
process (what a loop of single-stream recsm-run does, without its start-up), then the job with 1
and with 2 Ray workers (`run_many`, Ray start and stop included, each worker given cores/workers
threads). Ratios are taken within a round. Ray's per-stream overhead is the 1-worker job's time
minus the single-stream time, over the streams.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from recsm_export.many_streams import ManyStreamsRequest, run_many
from recsm_export.runtime import StreamRunner
from recsm_export.source_list import read_sources
from recsm_export.stream_job import RunOptions, run_stream
from recsm_export.streams import open_source


def single_streams(bundle: Path, specs, out: Path, threads: int) -> tuple[float, int]:
    started, frames = time.perf_counter(), 0
    runner = StreamRunner.open(bundle, threads=threads)
    for spec in specs:
        runner.new_stream()
        frames += run_stream(runner, open_source(spec.video, spec.right), RunOptions(out=out / spec.name)).frames
    return time.perf_counter() - started, frames


def many(bundle: Path, specs, out: Path, workers: int) -> tuple[float, int]:
    started = time.perf_counter()
    result = run_many(ManyStreamsRequest(bundle, specs, out, workers=workers), log=lambda m: None)
    if result.exit_code:
        raise SystemExit(f"the {workers}-worker job failed: {result.failed}")
    return time.perf_counter() - started, result.frames_computed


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
                              ("ray_1", lambda out: many(args.bundle, specs, out, 1)),
                              ("ray_2", lambda out: many(args.bundle, specs, out, 2))):
                out = scratch / f"{name}-{round_index}"
                seconds, frames = job(out)
                row[name] = {"seconds": seconds, "frames": frames, "fps": frames / seconds}
                shutil.rmtree(out)
            row["ray_overhead_ms_per_stream"] = 1000 * (row["ray_1"]["seconds"] - row["single"]["seconds"]) / args.streams
            row["ray_2_over_ray_1"] = row["ray_2"]["fps"] / row["ray_1"]["fps"]
            row["ray_2_over_single"] = row["ray_2"]["fps"] / row["single"]["fps"]
            rows.append(row)
    print(f"{args.streams} streams of {args.video} ({rows[0]['single']['frames']} frames in all), {cores} cores, {args.bundle}")
    print("| round | single-stream fps | Ray 1 worker fps | Ray 2 workers fps | 2 / 1 workers | 2 workers / single | Ray overhead ms/stream |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for index, row in enumerate(rows):
        print(f"| {index} | {row['single']['fps']:.1f} | {row['ray_1']['fps']:.1f} | {row['ray_2']['fps']:.1f} | "
              f"{row['ray_2_over_ray_1']:.2f} | {row['ray_2_over_single']:.2f} | {row['ray_overhead_ms_per_stream']:.0f} |")
    medians = {key: float(np.median([r[key] for r in rows])) for key in ("ray_2_over_ray_1", "ray_2_over_single", "ray_overhead_ms_per_stream")}
    print(f"medians: {medians}")
    if args.json:
        args.json.write_text(json.dumps({"streams": args.streams, "video": str(args.video), "cores": cores, "rounds": rows,
                                         "medians": medians}, indent=1))


if __name__ == "__main__":
    main()
