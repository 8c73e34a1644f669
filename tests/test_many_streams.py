"""Many streams on Ray (recsm-run --videos): outputs identical to single-stream runs, bad sources
failing alone, a killed worker's stream redone, an interrupted job resumed. Ray runs locally,
bound to 127.0.0.1, and is stopped by each job."""

import json
import os
import signal
import subprocess
import time
from dataclasses import replace

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

import ray  # noqa: E402,F401  (the ray extra: the README's test command installs it, so its absence is a failure)
pytestmark = [pytest.mark.ray, pytest.mark.slow]  # each test starts a local Ray

from recsm.data.clip_writer import write_clip_folders, write_side_by_side_video
from recsm.data.synthetic import generate_clip
from recsm_export.cli.run import app as run_app
from recsm_export.fleet.driver import ManyStreamsRequest, run_many
from recsm_export.fleet.job_lock import LOCK_FILE, JobLock
from recsm_export.fleet.job_manifest import JOB_FILE
from recsm_export.fleet.source_list import SourceListError, read_sources
from recsm_export.runtime.runner import StreamRunner
from recsm_export.stream.job import RunOptions, run_stream
from recsm_export.stream.source_spec import open_source

from .processes import cli_process

TIMING = ("seconds", "fps", "mean_latency_ms", "median_latency_ms_recent", "p90_latency_ms_recent")


def _long_clip(seed: int, frames: int):
    """A clip of `frames` frames made cheaply: a short generated clip, repeated."""
    short = generate_clip(seed, 64, 128, 4)
    reps = -(-frames // 4)
    tile = lambda a: np.concatenate([a] * reps)[:frames]
    return replace(short, left=tile(short.left), right=tile(short.right), disparity=tile(short.disparity), valid=tile(short.valid))


def _video_pair(clip, root, name, right_size=None):
    for view in ("left", "right"):
        size = right_size if (view == "right" and right_size) else (128, 64)
        writer = cv2.VideoWriter(str(root / f"{name}_{view}.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), 10, size)
        for frame in getattr(clip, view):
            writer.write(cv2.resize(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), size))
        writer.release()


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """A list file of 4 good sources (side-by-side video with ground truth, image folders, a video
    pair, a KITTI-style folder) and 2 broken ones (not a video; left and right of different sizes)."""
    root = tmp_path_factory.mktemp("many")
    clips = [generate_clip(910_000 + i, 64, 128, 3 + i) for i in range(4)]
    write_side_by_side_video(clips[0], root / "drive.mkv")
    write_clip_folders(clips[0], root / "drive_gt", images=False)
    write_clip_folders(clips[1], root / "robot")
    _video_pair(clips[2], root, "pair")
    kitti = root / "kitti"
    write_clip_folders(clips[3], root / "kitti_views")
    kitti.mkdir()
    (root / "kitti_views" / "left").rename(kitti / "image_2")
    (root / "kitti_views" / "right").rename(kitti / "image_3")
    (root / "broken.mkv").write_bytes(b"this is no video" * 100)
    _video_pair(clips[2], root, "mismatch", right_size=(96, 48))
    (root / "list.txt").write_text(
        "# source [--right VIDEO] [--gt DIR]\n"
        "drive.mkv --gt drive_gt/disp\n"
        "robot\n"
        "broken.mkv\n"
        "pair_left.mkv --right pair_right.mkv\n"
        "mismatch_left.mkv --right mismatch_right.mkv\n"
        "kitti\n")
    return root


def _single_stream(bundle, spec, out):
    runner = StreamRunner.open(bundle, threads=1)
    source = open_source(spec)
    return run_stream(runner, source, RunOptions(out=out, gt_dir=spec.gt))


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "stats.json"}


def _stats_without_timing(folder):
    stats = json.loads((folder / "stats.json").read_text())
    for key in TIMING:
        stats.pop(key, None)
        stats["runner"].pop(key, None)
    return stats


def _assert_same_as_single_stream(bundle, spec, folder, reference):
    if not reference.exists():
        _single_stream(bundle, spec, reference)
    assert _files(folder) == _files(reference), spec.name
    assert _stats_without_timing(folder) == _stats_without_timing(reference)


def test_source_list_names_every_source_and_rejects_a_bad_line(sources, tmp_path):
    specs = read_sources(sources / "list.txt")
    assert [s.name for s in specs] == ["drive", "robot", "broken", "pair_left", "mismatch_left", "kitti"]
    assert specs[0].gt == str(sources / "drive_gt" / "disp") and specs[3].right == str(sources / "pair_right.mkv")
    folder_specs = read_sources(sources)  # a folder: its videos and image folders, in name order
    assert [s.name for s in folder_specs] == ["broken", "drive", "kitti", "mismatch_left", "mismatch_right", "pair_left",
                                              "pair_right", "robot"]
    (tmp_path / "bad.txt").write_text("drive.mkv --left x.mkv\n")
    with pytest.raises(SourceListError, match=r"bad.txt:1: expected VIDEO"):
        read_sources(tmp_path / "bad.txt")


def test_two_workers_match_single_stream_runs_and_bad_sources_fail_alone(tiny_bundle, sources, tmp_path):

    bundle = tiny_bundle.bundle
    specs = read_sources(sources / "list.txt")
    result = run_many(ManyStreamsRequest(bundle, specs, tmp_path / "job", workers=2, threads=1), log=lambda m: None)
    assert result.ray_address.startswith("127.0.0.1:")
    assert not ray.is_initialized()  # the job stops the Ray it started
    assert result.exit_code == 3 and sorted(result.failed) == ["broken", "mismatch_left"]
    job = json.loads((tmp_path / "job" / JOB_FILE).read_text())
    states = {s["name"]: s for s in job["sources"]}
    assert "not a readable video" in states["broken"]["reason"]
    assert "sizes must match" in states["mismatch_left"]["reason"]
    for spec in specs:
        if spec.name in ("broken", "mismatch_left"):
            assert not (tmp_path / "job" / spec.name).exists()
            continue
        assert states[spec.name]["state"] == "done"
        _assert_same_as_single_stream(bundle, spec, tmp_path / "job" / spec.name, tmp_path / "single" / spec.name)
    assert states["drive"]["metrics"]["epe"] > 0  # --gt given in the list: metrics recorded
    assert sorted(p.name for p in (tmp_path / "job").iterdir()) == sorted([JOB_FILE, "drive", "robot", "pair_left", "kitti"])


def _wait_for(predicate, job_file, seconds=120):
    deadline = time.time() + seconds
    while time.time() < deadline:
        try:
            job = json.loads(job_file.read_text())
        except (OSError, ValueError):
            job = None
        if job is not None and predicate(job):
            return job
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting on {job_file}")


@pytest.fixture(scope="module")
def long_sources(tmp_path_factory):
    root = tmp_path_factory.mktemp("long-sources")
    write_side_by_side_video(generate_clip(920_000, 64, 128, 3), root / "a_short.mkv")
    for index, name in enumerate(("b_long", "c_long")):
        write_side_by_side_video(_long_clip(920_001 + index, 200), root / f"{name}.mkv")
    return root


def test_a_worker_killed_mid_stream_has_its_stream_redone(tiny_bundle, long_sources, tmp_path):
    bundle, out = tiny_bundle.bundle, tmp_path / "job"
    child = cli_process([bundle, "--videos", long_sources, "--out", out, "--workers", "2", "--threads", "1"],
                        stderr=subprocess.PIPE, text=True)
    try:
        job = _wait_for(lambda j: any(s["state"] == "running" and s["name"].endswith("long") and s["worker_pid"]
                                      for s in j["sources"]), out / JOB_FILE)
        victim = next(s for s in job["sources"] if s["state"] == "running" and s["name"].endswith("long"))
        os.kill(victim["worker_pid"], signal.SIGKILL)
        _, stderr = child.communicate(timeout=240)
    finally:
        child.kill()
    assert child.returncode == 0, stderr
    job = json.loads((out / JOB_FILE).read_text())
    record = next(s for s in job["sources"] if s["name"] == victim["name"])
    assert record["state"] == "done" and record["worker_deaths"] == 1
    assert record["notes"] == [f"worker {victim['worker_pid']} died mid-stream"]
    assert all(s["state"] == "done" for s in job["sources"])
    assert sorted(p.name for p in out.iterdir()) == sorted([JOB_FILE, "a_short", "b_long", "c_long"])  # no staging left
    for spec in read_sources(long_sources):
        folder = out / spec.name
        assert len(list((folder / "disp").iterdir())) == {"a_short": 3}.get(spec.name, 200)  # each frame once
        _assert_same_as_single_stream(bundle, spec, folder, tmp_path / "single" / spec.name)


def test_an_interrupted_job_resumes_skipping_the_done_source(tiny_bundle, long_sources, tmp_path):
    bundle, out = tiny_bundle.bundle, tmp_path / "job"
    args = [bundle, "--videos", long_sources, "--out", out, "--workers", "1", "--threads", "1"]
    child = cli_process(args, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda j: j["sources"][0]["state"] == "done", out / JOB_FILE)
        child.send_signal(signal.SIGINT)
        _, stderr = child.communicate(timeout=120)
    finally:
        child.kill()
    assert child.returncode == 130, stderr
    job = json.loads((out / JOB_FILE).read_text())
    states = [s["state"] for s in job["sources"]]
    assert states[0] == "done" and "pending" in states and "running" not in states, job  # the stream in flight went back
    assert all(s["worker_deaths"] == 0 for s in job["sources"]), job  # being stopped is not a worker's death
    assert not [p for p in out.iterdir() if p.name.startswith(".")], stderr  # the stopped stream's staging folder is gone
    done = out / "a_short"
    mtimes = {p: p.stat().st_mtime_ns for p in done.rglob("*")}
    rerun = cli_process(args, stderr=subprocess.PIPE, text=True)
    _, stderr = rerun.communicate(timeout=240)
    assert rerun.returncode == 0, stderr
    assert {p: p.stat().st_mtime_ns for p in done.rglob("*")} == mtimes, stderr  # skipped, not rewritten
    job = json.loads((out / JOB_FILE).read_text())
    assert all(s["state"] == "done" for s in job["sources"]), job
    for spec in read_sources(long_sources):
        _assert_same_as_single_stream(bundle, spec, out / spec.name, tmp_path / "single" / spec.name)


def test_a_job_folder_is_not_reused_with_other_settings_or_over_foreign_files(tiny_bundle, long_sources, tmp_path):
    from recsm_export.fleet.job_manifest import JobError
    from recsm_export.stream.output_folder import OutputExistsError

    bundle = tiny_bundle.bundle
    specs = read_sources(long_sources)[:1]
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("x")
    with pytest.raises(OutputExistsError, match="not a recsm-run job"):
        run_many(ManyStreamsRequest(bundle, specs, foreign, workers=1), log=lambda m: None)
    assert (foreign / "thesis.tex").read_text() == "x"
    with pytest.raises(OutputExistsError, match="input"):
        run_many(ManyStreamsRequest(bundle, specs, long_sources, workers=1), log=lambda m: None)
    out = tmp_path / "job"
    out.mkdir()
    (out / JOB_FILE).write_text(json.dumps({"format": "recsm-run-job/1", "settings": {"npy": True}, "sources": []}))
    with pytest.raises(JobError, match="other settings"):
        run_many(ManyStreamsRequest(bundle, specs, out, workers=1), log=lambda m: None)


@pytest.mark.parametrize("extra, message", [
    (["--video", "x.mkv"], "drop --video"),
    (["--resume"], "rerunning the command resumes the job"),
    ([], "--videos needs --out"),
])
def test_many_stream_options_that_do_not_fit_are_one_line_errors(tiny_bundle, long_sources, tmp_path, extra, message):
    from typer.testing import CliRunner

    from recsm_export.cli.run import app

    args = [str(tiny_bundle.bundle), "--videos", str(long_sources), *[str(tmp_path / a) if a == "job" else a for a in extra]]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1 and message in result.output, result.output
    assert not (tmp_path / "job").exists()


SMALL_BUNDLE = os.path.join(os.path.dirname(__file__), "data", "small-bundle")


@pytest.fixture()
def one_video(tmp_path):
    folder = tmp_path / "clips"
    folder.mkdir()
    write_side_by_side_video(generate_clip(920_100, 64, 128, 2), folder / "a.mkv")
    return folder


@pytest.mark.parametrize("address, message", [
    ("127.0.0.1:1", "--ray-address 127.0.0.1:1: nothing answers there within 5 s"),
    ("not-an-address", "--ray-address 'not-an-address': expected HOST:PORT"),
])
def test_a_ray_address_nobody_answers_at_is_one_line_in_seconds(one_video, tmp_path, address, message):
    started = time.monotonic()
    result = CliRunner().invoke(run_app, [SMALL_BUNDLE, "--videos", str(one_video), "--out", str(tmp_path / "job"),
                                          "--ray-address", address])
    assert result.exit_code == 1 and time.monotonic() - started < 30, result.output
    assert message in result.output and len(result.output.strip().splitlines()) == 1, result.output
    assert not (tmp_path / "job").exists()


def test_a_second_driver_on_a_job_in_use_is_refused_and_a_dead_drivers_lock_is_taken_over(one_video, tmp_path):
    job = tmp_path / "job"
    job.mkdir()
    owner = subprocess.Popen(["sleep", "60"])
    try:
        (job / LOCK_FILE).write_text(str(owner.pid))
        result = CliRunner().invoke(run_app, [SMALL_BUNDLE, "--videos", str(one_video), "--out", str(job)])
        assert result.exit_code == 1 and f"in use by another recsm-run --videos (process {owner.pid})" in result.output
        assert sorted(p.name for p in job.iterdir()) == [LOCK_FILE]  # nothing else touched
    finally:
        owner.kill()
        owner.wait()
    with JobLock(job):  # its owner is dead now: taken over, and given back at the end
        assert (job / LOCK_FILE).read_text() == str(os.getpid())
    assert not (job / LOCK_FILE).exists()


def test_a_rerun_sets_aside_an_edited_result_redoes_replaced_footage_and_a_name_clash_fails_alone(tmp_path):
    clips, out = tmp_path / "clips", tmp_path / "job"
    clips.mkdir()
    for name, seed in (("a", 1), ("job.json", 2)):
        write_side_by_side_video(generate_clip(920_200 + seed, 64, 128, 2), clips / f"{name}.mkv")
    (clips / "c.mkv").write_bytes(b"not yet a video")
    specs = read_sources(clips)
    assert [s.name for s in specs] == ["a", "c", "job.json-2"]  # never the job record's own name
    request = ManyStreamsRequest(SMALL_BUNDLE, specs, out, workers=1, threads=1)
    first = run_many(request, log=lambda m: None)
    assert first.exit_code == 3 and first.failed == ["c"] and json.loads((out / JOB_FILE).read_text())["format"]

    (out / "a" / "notes.txt").write_text("mine")  # the user's file in a done result
    (out / "c").mkdir()  # the user's own folder under a result's name
    (out / "c" / "mine.txt").write_text("mine too")
    write_side_by_side_video(generate_clip(920_203, 64, 128, 2), clips / "c.mkv")
    write_side_by_side_video(generate_clip(920_204, 64, 128, 3), clips / "job.json.mkv")  # other footage, same path
    notes = []
    second = run_many(request, log=notes.append)
    assert (out / "a.changed-1" / "notes.txt").read_text() == "mine" and not (out / "a" / "notes.txt").exists()
    assert (out / "c" / "mine.txt").read_text() == "mine too" and sorted(p.name for p in (out / "c").iterdir()) == ["mine.txt"]
    records = {r["name"]: r for r in json.loads((out / JOB_FILE).read_text())["sources"]}
    assert records["c"]["state"] == "failed" and "cannot be put in place" in records["c"]["reason"]
    assert records["c"]["attempts"] == 2 and records["c"]["notes"][0].startswith("failed before")  # tried again
    _assert_same_as_single_stream(SMALL_BUNDLE, specs[0], out / "a", tmp_path / "single")
    assert records["a"]["state"] == records["job.json-2"]["state"] == "done"
    assert records["job.json-2"]["frames"] == 3 and any("its source changed" in n for n in records["job.json-2"]["notes"])
    assert second.exit_code == 3 and second.frames_computed == 2 + 3
    assert any("set aside as a.changed-1" in n for n in notes)


def test_without_ray_videos_is_refused_before_the_job_folder_exists(one_video, tmp_path, monkeypatch):
    """Issue 48.4: a job that cannot start leaves no job.json that a later run would refuse as other settings."""
    import importlib.util

    import recsm_export.extras

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(recsm_export.extras.importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real_find_spec(name, *a))
    result = CliRunner().invoke(run_app, [SMALL_BUNDLE, "--videos", str(one_video), "--out", str(tmp_path / "job")])
    assert result.exit_code == 1 and "needs the 'ray' extra" in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1 and not (tmp_path / "job").exists()


def test_the_fleet_carries_the_confidence_options_and_a_rerun_with_others_is_refused(one_video, tmp_path):
    from recsm_export.export.pipeline import export_bundle

    from .conftest import tiny_options

    bundle = tmp_path / "bundle"
    export_bundle(tiny_options(bundle, k=[1], frames=2), log=lambda m: None)
    job = tmp_path / "job"
    result = CliRunner().invoke(run_app, [str(bundle), "--videos", str(one_video), "--out", str(job), "--workers", "1", "--threads", "1",
                                          "--npy", "--confidence", "--min-confidence", "0.5"])
    assert result.exit_code == 0, result.output
    settings = json.loads((job / JOB_FILE).read_text())["settings"]
    assert settings["confidence"] is True and settings["min_confidence"] == 0.5
    assert sorted(p.name for p in (job / "a" / "confidence").iterdir()) == ["000000.npy", "000000.png", "000001.npy", "000001.png"]
    stats = json.loads((job / "a" / "stats.json").read_text())
    assert stats["confidence"]["min_confidence"] == 0.5 and len(stats["confidence"]["kept_density_per_frame"]) == 2
    single = tmp_path / "single"
    assert CliRunner().invoke(run_app, [str(bundle), "--video", str(one_video / "a.mkv"), "--out", str(single), "--threads", "1",
                                        "--npy", "--confidence", "--min-confidence", "0.5"]).exit_code == 0
    assert _files(job / "a") == _files(single)  # the fleet's outputs are the single stream's, byte for byte
    again = CliRunner().invoke(run_app, [str(bundle), "--videos", str(one_video), "--out", str(job), "--workers", "1",
                                         "--npy", "--confidence", "--min-confidence", "0.25"])
    assert again.exit_code == 1 and "min_confidence" in again.output, again.output


def test_a_bundle_whose_graphs_do_not_match_its_manifest_is_refused_before_the_job_folder_exists(one_video, tmp_path):
    """Issue 56.8: the step graph's file replaced (its checksum updated): the single stream refuses it at open, and so
    does the fleet, in one line, before Ray starts or job.json exists, so the fixed bundle's rerun is not refused."""
    import hashlib
    import shutil

    bundle = tmp_path / "bundle"
    shutil.copytree(SMALL_BUNDLE, bundle)
    shutil.copy(bundle / "init.onnx", bundle / "recsm_k1.onnx")  # two inputs where the manifest declares three
    manifest = json.loads((bundle / "manifest.json").read_text())
    data = (bundle / "recsm_k1.onnx").read_bytes()
    manifest["files"]["recsm_k1.onnx"] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    (bundle / "manifest.json").write_text(json.dumps(manifest))
    job = tmp_path / "job"
    result = CliRunner().invoke(run_app, [str(bundle), "--videos", str(one_video), "--out", str(job)])
    assert result.exit_code == 1, result.output
    assert len(result.output.strip().splitlines()) == 1 and "bundle failed verification" in result.output, result.output
    assert "graph 'recsm_k1' declares inputs" in result.output
    assert not job.exists()
