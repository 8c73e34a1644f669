"""benchmarks/stream_throughput.py measures one stream's memory in a process of its own, so what the benchmark's
runs before it leave allocated (or freed but kept by the allocator) is not read as the stream's."""

from pathlib import Path

import numpy as np

from recsm.data.clip_writer import write_side_by_side_video
from recsm.data.synthetic import generate_clip

from .confidence_bundle import SMALL_BUNDLE

ROOT = Path(__file__).resolve().parents[1]
BALLAST_MB = 300


def test_the_stream_memory_is_not_the_benchmark_process_memory(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import stream_throughput

    video = tmp_path / "clip.mkv"
    write_side_by_side_video(generate_clip(31, 64, 128, 5), video)
    ballast = np.ones(BALLAST_MB * 1_000_000 // 8)  # resident in this process while the stream is measured
    here = stream_throughput.rss_mb()
    at_50, at_55 = stream_throughput.memory_growth(SMALL_BUNDLE, video, 1, 55, 1)
    assert ballast[-1] == 1.0
    assert 0 < at_50 < here - BALLAST_MB / 2 and 0 < at_55 < here - BALLAST_MB / 2, (at_50, at_55, here)
