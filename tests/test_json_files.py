"""Every JSON file the toolkit writes is strict JSON (issue 56.10): stats.json, job.json, the bundle's manifest,
validation and profile files, and the reports all parse with a parser that refuses NaN and Infinity, the figures
with nothing to measure written as null. Each is written by the code that writes it in use, in the cases that
used to leave a bare NaN: D1 on no kept pixel, a one-frame run's TEPE, a resume that computes no frame."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from recsm.data.clip_writer import write_clip_folders, write_side_by_side_video
from recsm.data.synthetic import generate_clip
from recsm_export.cli.run import app
from recsm_export.files.json_text import json_text

from .confidence_bundle import SMALL_BUNDLE, confidence_bundle
from .test_run_cli import _interrupted_run

ROOT = Path(__file__).parent.parent


def _refuse(token):
    raise ValueError(f"not strict JSON: a bare {token}")


def strict(text: str):
    return json.loads(text, parse_constant=_refuse)


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    clip = generate_clip(920_300, 64, 128, 3)
    write_clip_folders(clip, root / "folders")
    write_side_by_side_video(clip, root / "sbs.mkv")
    return root


def test_the_strict_writer_writes_null_for_what_has_no_value():
    text = json_text({"nan": float("nan"), "inf": np.float32("inf"), "list": [1.0, -np.inf, np.int64(3)], "array": np.array([np.nan, 2.0])})
    assert strict(text) == {"nan": None, "inf": None, "list": [1.0, None, 3], "array": [None, 2.0]}


def test_stats_json_is_strict_where_figures_have_nothing_to_measure(inputs, tmp_path):
    video, gt = inputs / "sbs.mkv", inputs / "folders" / "disp"
    bundle = confidence_bundle(tmp_path / "bundle")
    kept_none = tmp_path / "kept-none"  # --min-confidence 1 keeps no pixel: D1 on the kept pixels has nothing to measure
    assert run(bundle, "--video", video, "--out", kept_none, "--gt", gt, "--min-confidence", "1", "--threads", "1").exit_code == 0
    stats = strict((kept_none / "stats.json").read_text())
    assert stats["metrics"]["mean"]["d1_kept"] is None and stats["metrics"]["per_frame"][0]["d1_kept"] is None
    one_frame = tmp_path / "one-frame"  # TEPE needs two frames
    assert run(SMALL_BUNDLE, "--video", video, "--out", one_frame, "--gt", gt, "--max-frames", "1", "--threads", "1").exit_code == 0
    assert strict((one_frame / "stats.json").read_text())["metrics"]["mean"]["tepe"] is None
    nothing_left = tmp_path / "nothing-left"  # stopped after its last frame: the resume computes none
    _interrupted_run(SMALL_BUNDLE, video, nothing_left, 3)
    assert run(SMALL_BUNDLE, "--video", video, "--out", nothing_left, "--resume", "--threads", "1").exit_code == 0
    stats = strict((nothing_left / "stats.json").read_text())
    assert stats["frames"] == 3 and stats["runner"]["median_latency_ms_recent"] is None


def test_job_json_is_strict(tmp_path):
    from recsm_export.fleet.job_manifest import JobManifest
    from recsm_export.fleet.source_list import SourceSpec

    job = JobManifest.open(tmp_path, {"bundle": "b"}, [SourceSpec("a", str(tmp_path / "a.mkv"))])
    job.sources[0].metrics = {"d1": 0.1, "tepe": float("nan"), "d1_kept": np.float64("nan")}
    job.save()
    assert strict(job.path.read_text())["sources"][0]["metrics"] == {"d1": 0.1, "tepe": None, "d1_kept": None}


def test_the_bundles_json_files_are_strict(tmp_path):
    """manifest.json, validation.json and profile.json are written by one function; a profile of a provider that ran
    no step (NaN timings) is written null."""
    from recsm_export.export.bundle import write_json
    from recsm_export.runtime.manifest import Manifest

    manifest = json.loads((SMALL_BUNDLE / "manifest.json").read_text())
    write_json(tmp_path / "manifest.json", Manifest.from_dict(manifest).to_dict())
    assert strict((tmp_path / "manifest.json").read_text())["schema_version"] == manifest["schema_version"]
    write_json(tmp_path / "profile.json", {"cpu": {"median_ms": float("nan"), "fps": float("inf"), "path": tmp_path}})
    assert strict((tmp_path / "profile.json").read_text()) == {"cpu": {"median_ms": None, "fps": None, "path": str(tmp_path)}}


def test_no_module_writes_json_but_through_the_strict_writer():
    """The reports (recsm-eval, recsm-compare, recsm-train-confidence, the training log), the texture bank's bank.json
    and the benchmarks' files: every JSON written to a file goes through json_text."""
    offenders = []
    for path in [*ROOT.glob("recsm/**/*.py"), *ROOT.glob("recsm_export/**/*.py"), *ROOT.glob("benchmarks/*.py")]:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"json\.dump\(|(write_text|write|write_file_atomically)\(.*json\.dumps\(", line):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, offenders
