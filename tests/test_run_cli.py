import json
import os
import re
import shutil
import threading
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from recsm.data.clip_writer import write_clip_folders, write_side_by_side_video
from recsm_export.files.disparity_io import read_kitti_png
from recsm.data.synthetic import generate_clip
from recsm_export.cli.run import app
from recsm_export.runtime import StreamRunner

from .processes import cli_process

cli = CliRunner()


@pytest.fixture(scope="module")
def clip():
    return generate_clip(900_003, 64, 128, 4)


@pytest.fixture(scope="module")
def inputs(clip, tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    write_clip_folders(clip, root / "folders")
    write_side_by_side_video(clip, root / "sbs.mkv")
    for view in ("left", "right"):
        writer = cv2.VideoWriter(str(root / f"{view}.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), 10, (128, 64))
        for frame in getattr(clip, view):
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.release()
    kitti = root / "kitti"
    shutil.copytree(root / "folders" / "left", kitti / "image_2")
    shutil.copytree(root / "folders" / "right", kitti / "image_3")
    return root


def run(*args):
    return cli.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("layout", ["sbs", "pair", "folders", "kitti"])
def test_full_run_in_each_layout_with_ground_truth(tiny_bundle, inputs, tmp_path, layout, clip):
    source = {"sbs": ["--video", inputs / "sbs.mkv"], "pair": ["--video", inputs / "left.mkv", "--right", inputs / "right.mkv"],
              "folders": ["--video", inputs / "folders"], "kitti": ["--video", inputs / "kitti"]}[layout]
    out = tmp_path / "out"
    result = run(tiny_bundle.bundle, *source, "--out", out, "--gt", inputs / "folders" / "disp", "--npy", "--preview")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "disp").iterdir()) == [f"{i:06d}.png" for i in range(4)]
    disp, _ = read_kitti_png(out / "disp" / "000003.png")
    np.testing.assert_allclose(disp, np.load(out / "npy" / "000003.npy").clip(1 / 256), atol=1 / 256)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 4 and stats["runner"]["keyframes"] == 1
    # With a confidence (the tiny bundle has one), the area of each frame's sparsification curve too.
    assert stats["metrics"]["frames_scored"] == 4 and set(stats["metrics"]["mean"]) == {"epe", "d1", "bad3", "tepe", "ause",
                                                                                            "sparsification_area"}
    assert "EPE" in result.output and "D1" in result.output
    preview = cv2.VideoCapture(str(out / "preview.mp4"))
    ok, frame = preview.read()
    assert ok and frame.shape == (64, 256, 3)


def test_existing_results_are_never_silently_replaced(tiny_bundle, inputs, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out)
    assert result.exit_code == 1 and "--overwrite" in result.output
    assert (out / "mine.txt").read_text() == "keep me"
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--overwrite", "--max-frames", "2")
    assert result.exit_code == 1 and "not an earlier recsm-run result" in result.output  # --overwrite replaces results only
    assert (out / "mine.txt").read_text() == "keep me"


def test_overwrite_replaces_an_earlier_result(tiny_bundle, inputs, tmp_path):
    out = tmp_path / "out"
    assert run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--max-frames", "3").exit_code == 0
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--overwrite", "--max-frames", "2")
    assert result.exit_code == 0 and len(list((out / "disp").iterdir())) == 2


@pytest.mark.parametrize("victim", ["input folder", "input video", "bundle"])
def test_overwrite_never_replaces_an_input(tiny_bundle, inputs, tmp_path, victim):
    bundle = tmp_path / "bundle"
    shutil.copytree(tiny_bundle.bundle, bundle)
    folder = tmp_path / "frames"
    shutil.copytree(inputs / "folders", folder)
    video = inputs / "sbs.mkv"
    source, out = {"input folder": (folder, folder), "input video": (video, video), "bundle": (video, bundle)}[victim]
    before = sorted(p.name for p in out.iterdir()) if out.is_dir() else out.stat().st_size
    result = run(bundle, "--video", source, "--out", out, "--overwrite", "--max-frames", "1")
    assert result.exit_code == 1 and "would replace the input" in result.output
    assert (sorted(p.name for p in out.iterdir()) if out.is_dir() else out.stat().st_size) == before


def test_bad_ground_truth_fails_before_earlier_results_are_replaced(tiny_bundle, inputs, tmp_path):
    out = tmp_path / "out"
    assert run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--max-frames", "2").exit_code == 0
    empty = tmp_path / "gt"
    empty.mkdir()
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--overwrite", "--gt", empty)
    assert result.exit_code == 1 and "no KITTI disparity PNGs" in result.output
    assert len(list((out / "disp").iterdir())) == 2


@pytest.mark.parametrize("option, value", [("--max-frames", "0"), ("--max-frames", "-3"), ("--keyframe-every", "0"),
                                           ("--ply-every", "-1"), ("--threads", "-3"), ("--workers", "0"), ("--fit", "stretch"),
                                           ("--k", "0"), ("--resume-every", "0"), ("--min-confidence", "2"),
                                           ("--png-compression", "10"), ("--png-compression", "-1")])
def test_a_bad_option_value_is_a_usage_error(tiny_bundle, inputs, tmp_path, option, value):
    """Issue 36.17: exit 2 for a bad value, as the README promises, before anything is read or written."""
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", tmp_path / "out", option, value)
    assert result.exit_code == 2 and option in result.output, result.output
    assert not (tmp_path / "out").exists()


def test_png_compression_changes_the_file_size_never_the_pixels(tiny_bundle, inputs, tmp_path):
    """The default stores the PNGs (the writer's CPU time, docs/experiments.md png-settings); any zlib level gives
    the same disparity and confidence, and every file stays a PNG a KITTI reader opens."""
    written = {}
    for level in (None, "9"):
        out = tmp_path / f"level-{level}"
        extra = ["--png-compression", level] if level else []
        result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--confidence", *extra)
        assert result.exit_code == 0, result.output
        written[level] = out
    for folder in ("disp", "confidence"):
        stored_files, deflated_files = sorted((written[None] / folder).iterdir()), sorted((written["9"] / folder).iterdir())
        assert [p.name for p in stored_files] == [p.name for p in deflated_files] == [f"{i:06d}.png" for i in range(4)]
        for stored, deflated in zip(stored_files, deflated_files):
            pixels = cv2.imread(str(stored), cv2.IMREAD_UNCHANGED)
            assert pixels.dtype == np.uint16
            np.testing.assert_array_equal(pixels, cv2.imread(str(deflated), cv2.IMREAD_UNCHANGED))
            assert stored.stat().st_size >= pixels.nbytes > deflated.stat().st_size  # stored: 2 bytes a pixel and more


def _video(path, frames, size=(128, 64), fourcc="FFV1"):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, size)
    for i in range(frames):
        writer.write(np.full((size[1], size[0], 3), 40 * i % 255, np.uint8))
    writer.release()
    return path


def test_bad_inputs_give_one_line_errors(tiny_bundle, inputs, tmp_path):
    not_video = tmp_path / "notes.mp4"
    not_video.write_text("hello")
    empty = tmp_path / "empty"
    (empty / "left").mkdir(parents=True)
    (empty / "right").mkdir()
    small = _video(tmp_path / "small.mkv", 2, size=(96, 64))
    cases = [
        (["--video", tmp_path / "absent.mkv"], "no such file"),
        (["--video", not_video], "not a readable video"),
        (["--video", inputs / "left.mkv", "--right", small], "sizes must match"),
        (["--video", empty], "no images"),
    ]
    for args, message in cases:
        result = run(tiny_bundle.bundle, *args, "--out", tmp_path / "never")
        assert result.exit_code == 1, (args, result.output)
        assert message in result.output, (args, result.output)
        assert "Traceback" not in result.output
    assert not (tmp_path / "never").exists()


def test_unequal_streams_process_the_common_frames(tiny_bundle, inputs, tmp_path):
    short = tmp_path / "right_short.mkv"
    writer = cv2.VideoWriter(str(short), cv2.VideoWriter_fourcc(*"FFV1"), 10, (128, 64))
    for frame in generate_clip(900_003, 64, 128, 3).right:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    result = run(tiny_bundle.bundle, "--video", inputs / "left.mkv", "--right", short, "--out", tmp_path / "o")
    assert result.exit_code == 3, result.output
    assert "left has 4 frames, right has 3" in result.output
    assert len(list((tmp_path / "o" / "disp").iterdir())) == 3


def test_frame_that_fails_to_decode_mid_video_is_reported(tiny_bundle, tmp_path):
    clip = generate_clip(5, 64, 128, 12)
    video = write_side_by_side_video(clip, tmp_path / "clip.avi")  # MJPG: frames are independent
    data = video.read_bytes()
    video.write_bytes(data[: int(len(data) * 0.6)])  # cut in the middle of the stream
    result = run(tiny_bundle.bundle, "--video", video, "--out", tmp_path / "o")
    assert result.exit_code == 3, result.output
    assert "failed to decode" in result.output
    written = len(list((tmp_path / "o" / "disp").iterdir()))
    assert 0 < written < 12
    assert json.loads((tmp_path / "o" / "stats.json").read_text())["frames"] == written


@pytest.mark.slow
def test_a_damaged_ffv1_stream_that_still_decodes_is_a_problem(tiny_bundle, tmp_path):
    video = write_side_by_side_video(generate_clip(5, 64, 128, 12), tmp_path / "clip.mkv")
    data = bytearray(video.read_bytes())
    at = int(len(data) * 0.3)
    data[at:at + 4096] = bytes(4096)  # inside frame data: FFmpeg still hands back all 12 frames, with slice CRC errors
    video.write_bytes(bytes(data))
    result = run(tiny_bundle.bundle, "--video", video, "--out", tmp_path / "o")
    assert result.exit_code == 3, result.output
    assert "the video decoder reported" in result.output and "CRC mismatch" in result.output
    stats = json.loads((tmp_path / "o" / "stats.json").read_text())
    assert stats["frames"] == 12 and any("decoder reported" in p for p in stats["problems"])


def test_grayscale_frames_get_a_warning(tiny_bundle, clip, tmp_path):
    grey = replace(clip, left=np.repeat(clip.left.mean(-1, keepdims=True).astype(np.uint8), 3, -1),
                   right=np.repeat(clip.right.mean(-1, keepdims=True).astype(np.uint8), 3, -1))
    video = write_side_by_side_video(grey, tmp_path / "grey.mkv")
    result = run(tiny_bundle.bundle, "--video", video, "--out", tmp_path / "o")
    assert result.exit_code == 0, result.output
    assert "warning: grayscale frames" in result.output
    assert json.loads((tmp_path / "o" / "stats.json").read_text())["runner"]["warnings"]


def test_bundle_that_fails_verification_is_refused(tiny_bundle, inputs, tmp_path):
    copy = tmp_path / "bundle"
    shutil.copytree(tiny_bundle.bundle, copy)
    (copy / "recsm_k1.onnx").unlink()
    result = run(copy, "--video", inputs / "sbs.mkv", "--out", tmp_path / "o")
    assert result.exit_code == 1
    assert "bundle failed verification" in result.output and "recsm_k1.onnx" in result.output


def test_odd_side_by_side_width_is_refused(tiny_bundle, tmp_path, monkeypatch):
    # OpenCV's writers round widths to even numbers, so the decoder is given an odd frame directly.
    import recsm_export.stream.sources as streams

    class OddVideo:
        def __init__(self, path):
            self.first, self.fps, self.declared = np.zeros((64, 255, 3), np.uint8), 10.0, 2

    monkeypatch.setattr(streams, "_Video", OddVideo)
    result = run(tiny_bundle.bundle, "--video", tmp_path / "odd.mkv", "--out", tmp_path / "o")
    assert result.exit_code == 1 and "side-by-side width 255 is odd" in result.output


def test_ground_truth_is_paired_by_name_not_position(tiny_bundle, inputs, tmp_path):
    reference = run(tiny_bundle.bundle, "--video", inputs / "folders", "--out", tmp_path / "a", "--gt", inputs / "folders" / "disp")
    assert reference.exit_code == 0, reference.output
    gt = tmp_path / "gt"
    shutil.copytree(inputs / "folders" / "disp", gt)
    shutil.copy(gt / "000000.png", gt / "0000-extra.png")  # sorts first: by position it would shift every frame
    shifted = run(tiny_bundle.bundle, "--video", inputs / "folders", "--out", tmp_path / "b", "--gt", gt)
    assert shifted.exit_code == 0, shifted.output
    a = json.loads((tmp_path / "a" / "stats.json").read_text())["metrics"]
    b = json.loads((tmp_path / "b" / "stats.json").read_text())["metrics"]
    assert a["mean"] == b["mean"] and b["frames_scored"] == 4


def test_ground_truth_named_unlike_every_frame_is_an_error(tiny_bundle, inputs, tmp_path):
    gt = tmp_path / "gt"
    gt.mkdir()
    for i, png in enumerate(sorted((inputs / "folders" / "disp").iterdir())):
        shutil.copy(png, gt / f"frame_{i}.png")
    result = run(tiny_bundle.bundle, "--video", inputs / "folders", "--out", tmp_path / "out", "--gt", gt)
    assert result.exit_code == 1 and "pairs them by file name" in result.output
    assert not (tmp_path / "out").exists()


def test_a_full_disk_stops_the_run_with_one_line_and_no_truncated_file(tiny_bundle, inputs, tmp_path, monkeypatch):
    import errno
    import os

    from recsm_export.files import staging

    real_fsync, real_write = os.fsync, staging.write_file_atomically
    disk_full, pngs = [False], []

    def fsync(fd):  # the data is in the file, the disk refuses to keep it
        if disk_full[0]:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    def write_png_file(path, data):  # the disk fills up at the third PNG
        pngs.append(path)
        disk_full[0] = len(pngs) == 3
        try:
            return real_write(path, data)
        finally:
            disk_full[0] = False

    monkeypatch.setattr(staging.os, "fsync", fsync)
    monkeypatch.setattr("recsm_export.files.disparity_io.write_file_atomically", write_png_file)
    out = tmp_path / "out"
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out)
    assert result.exit_code == 1
    message = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(message) == 1 and "000002.png" in message[0] and "No space left on device" in message[0]
    files = sorted(p.name for p in (out / "disp").iterdir())
    assert files == ["000000.png", "000001.png"]  # complete files only, no partial one under any name
    for name in files:
        assert read_kitti_png(out / "disp" / name)[0].shape == (64, 128)


@pytest.fixture(scope="module")
def long_video(tmp_path_factory):
    clip = generate_clip(900_005, 64, 128, 24)
    path = tmp_path_factory.mktemp("long") / "sbs.mkv"
    write_side_by_side_video(clip, path)
    return path


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".") and p.name != "stats.json"}


@pytest.mark.slow
def test_a_killed_run_leaves_complete_files_and_resume_finishes_it_identically(tiny_bundle, long_video, tmp_path):
    import signal
    import subprocess
    import time

    reference = tmp_path / "reference"
    assert run(tiny_bundle.bundle, "--video", long_video, "--out", reference, "--npy", "--threads", "1").exit_code == 0
    expected = _files(reference)
    rng = np.random.default_rng(5)
    for attempt in range(3):
        out = tmp_path / f"killed{attempt}"
        args = [str(tiny_bundle.bundle), "--video", str(long_video), "--out", str(out), "--npy", "--threads", "1"]
        child = cli_process(args, stderr=subprocess.DEVNULL)
        target = int(rng.integers(2, 18))
        deadline = time.time() + 120
        while not (out / "npy").is_dir() or len([p for p in (out / "npy").iterdir() if not p.name.startswith(".")]) < target:
            assert child.poll() is None and time.time() < deadline, "the run ended before the kill"
            time.sleep(0.01)
        child.send_signal(signal.SIGKILL)
        child.wait()
        for path in out.rglob("*"):  # every file under a real name is complete and readable
            if path.is_file() and not path.name.startswith("."):
                if path.suffix == ".png":
                    assert read_kitti_png(path)[0].shape == (64, 128)
                elif path.suffix == ".npy":
                    assert np.load(path).shape == (64, 128)
        result = run(tiny_bundle.bundle, "--video", long_video, "--out", out, "--npy", "--threads", "1", "--resume")
        assert result.exit_code == 0, result.output
        assert "resumed at frame" in result.output
        assert _files(out) == expected
        assert not list(out.rglob(".*.partial*")) and not (out / ".recsm-resume.npz").exists()


@pytest.mark.slow
def test_sigterm_finishes_the_frame_in_flight_and_exits_143(tiny_bundle, long_video, tmp_path):
    import signal
    import subprocess
    import time

    out = tmp_path / "out"
    args = [str(tiny_bundle.bundle), "--video", str(long_video), "--out", str(out), "--threads", "1"]
    child = cli_process(args, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "disp").is_dir() or len(list((out / "disp").iterdir())) < 3:
        assert child.poll() is None and time.time() < deadline
        time.sleep(0.01)
    started = time.time()
    child.send_signal(signal.SIGTERM)
    _, stderr = child.communicate(timeout=60)
    assert child.returncode == 143 and time.time() - started < 10, stderr
    stats = json.loads((out / "stats.json").read_text())
    assert stats["interrupted"] == "SIGTERM" and stats["frames"] == len(list((out / "disp").iterdir())) < 24
    resumed = run(tiny_bundle.bundle, "--video", long_video, "--out", out, "--resume", "--threads", "1")
    assert resumed.exit_code == 0 and len(list((out / "disp").iterdir())) == 24


def _resumable(bundle, video, out):
    """A result folder as a run stopped after frame 1 leaves it: its files, and the resume file's contents."""
    _interrupted_run(bundle, video, out, 2)
    with np.load(out / ".recsm-resume.npz") as data:
        return {key: data[key] for key in data.files if key != "next_frame"}


@pytest.mark.parametrize("damage, message", [
    (lambda path, s: path.write_bytes(path.read_bytes()[:100]), "is damaged"),                               # truncated
    (lambda path, s: path.write_bytes(b""), "is damaged"),                                                    # empty
    (lambda path, s: np.savez(path, **s), "has no valid next_frame"),                                         # key missing
    (lambda path, s: np.savez(path, next_frame=np.int64(-5), **s), r"has no valid next_frame .*got -5"),     # hand-edited
    (lambda path, s: np.savez(path, next_frame=np.int64(2), **{**s, "state": np.full((1, 1, 64, 128), np.nan, np.float32)}),
     "state contains non-finite values"),
    (lambda path, s: np.savez(path, next_frame=np.int64(2), **{**s, "state": np.zeros((1, 1, 32, 64), np.float32)}),
     r"the snapshot's state is \(1, 1, 32, 64\)"),
])
def test_a_damaged_resume_file_is_one_line_and_nothing_changes(tiny_bundle, inputs, tmp_path, damage, message):
    """Issue 36.10 and 36.12: every field of the resume file is checked before anything is written."""
    out = tmp_path / "out"
    snapshot = _resumable(tiny_bundle.bundle, inputs / "sbs.mkv", out)
    damage(out / ".recsm-resume.npz", snapshot)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--resume")
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: --resume:") and re.search(message, errors[0]), result.output
    assert "Traceback" not in result.output
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_an_error_naming_brackets_prints_them(tmp_path):
    """Messages are not read as rich markup: '[1]' in a path, or an extra's name, stays in the line."""
    bundle = Path(__file__).parent / "data" / "small-bundle"
    result = run(bundle, "--video", tmp_path / "clip[1].mkv", "--out", tmp_path / "out")
    assert result.exit_code == 1 and "clip[1].mkv: no such file" in result.output, result.output


def test_frame_counts_are_what_was_decoded_not_what_a_container_declares(tmp_path):
    """Two MPEG-TS files end to end: the container declares the first one's 6 frames and holds 11."""
    bundle = Path(__file__).parent / "data" / "small-bundle"
    parts = [_video(tmp_path / f"part{i}.ts", n, fourcc="mpg2") for i, n in enumerate((6, 5))]
    joined = tmp_path / "left.ts"
    joined.write_bytes(parts[0].read_bytes() + parts[1].read_bytes())
    assert cv2.VideoCapture(str(joined)).get(cv2.CAP_PROP_FRAME_COUNT) == 6
    right = _video(tmp_path / "right.mkv", 11)
    result = run(bundle, "--video", joined, "--right", right, "--out", tmp_path / "same", "--threads", "1")
    assert result.exit_code == 0 and "problem" not in result.output, result.output
    assert len(list((tmp_path / "same" / "disp").iterdir())) == 11
    short = _video(tmp_path / "short.mkv", 4)
    result = run(bundle, "--video", joined, "--right", short, "--out", tmp_path / "short", "--threads", "1")
    assert result.exit_code == 3 and "left has 11 frames, right has 4: processed the 4 common frames" in result.output


def _interrupted_run(bundle, video, out, after: int, **options):
    """A run stopped by SIGINT (what Ctrl-C does) after `after` frames: its resume file is left for --resume."""
    import os
    import signal

    from recsm_export.stream.job import RunOptions, run_stream
    from recsm_export.stream.source_spec import SourceSpec, open_source

    def interrupt(frames, fps):
        if frames == after:
            os.kill(os.getpid(), signal.SIGINT)

    runner = StreamRunner.open(bundle, threads=1, **{k: options.pop(k) for k in ("k", "keyframe_every", "providers") if k in options})
    result = run_stream(runner, open_source(SourceSpec(video=str(video))), RunOptions(out=out, **options), progress=interrupt)
    assert result.interrupted == signal.SIGINT and result.frames == after


@pytest.mark.slow
def test_resume_refuses_another_bundle_source_or_outputs_naming_the_difference(tiny_bundle, inputs, long_video, tmp_path):
    small = Path(__file__).parent / "data" / "small-bundle"  # also 64x128 and K=1: only its weights differ
    out = tmp_path / "out"
    _interrupted_run(small, long_video, out, 3, write_npy=True)
    before = _files(out)
    for extra, named in ((["--k", "1"], "bundle"), ([], "source"), (["--no-png"], "png"), (["--keyframe-every", "5"], "keyframe_every")):
        bundle = tiny_bundle.bundle if named == "bundle" else small
        video = inputs / "sbs.mkv" if named == "source" else long_video
        result = run(bundle, "--video", video, "--out", out, "--npy", "--threads", "1", "--resume", *extra)
        assert result.exit_code == 1 and f"its {named} differ(s)" in result.output, (named, result.output)
        assert _files(out) == before  # nothing written
    result = run(small, "--video", long_video, "--out", out, "--threads", "1", "--resume")  # without --npy
    assert result.exit_code == 1 and "its npy differ(s)" in result.output


def test_metrics_after_a_resume_with_ground_truth_cover_every_frame(inputs, tmp_path, clip):
    small = Path(__file__).parent / "data" / "small-bundle"
    video, gt = inputs / "sbs.mkv", inputs / "folders" / "disp"
    reference, out = tmp_path / "reference", tmp_path / "out"
    assert run(small, "--video", video, "--out", reference, "--gt", gt, "--threads", "1").exit_code == 0
    _interrupted_run(small, video, out, 2, gt_dir=gt)
    result = run(small, "--video", video, "--out", out, "--gt", gt, "--threads", "1", "--resume")
    assert result.exit_code == 0, result.output
    resumed, whole = (json.loads((folder / "stats.json").read_text())["metrics"] for folder in (out, reference))
    assert resumed["frames_scored"] == whole["frames_scored"] == len(clip)
    assert resumed == whole  # every frame's EPE, D1, bad-3 and TEPE (the first resumed frame's too)


def test_one_input_at_a_time_and_bag_options_only_with_a_bag(inputs, tmp_path):
    bundle = Path(__file__).parent / "data" / "small-bundle"
    result = run(bundle, "--video", inputs / "sbs.mkv", "--camera", "0", "--out", tmp_path / "out")
    assert result.exit_code == 1 and "name the input once" in result.output and "--video, --camera" in result.output
    result = run(bundle, "--video", inputs / "sbs.mkv", "--out-bag", tmp_path / "o.bag", "--out", tmp_path / "out")
    assert result.exit_code == 1 and "--out-bag belong to a bag input" in result.output
    result = run(bundle, "--camera", "0")
    assert result.exit_code == 1 and "--camera needs --out DIR" in result.output
    assert not (tmp_path / "out").exists()


def test_overwrite_never_replaces_a_folder_without_the_marker(tiny_bundle, inputs, tmp_path):
    """Issue 48.1: a stats.json and a disp/ folder are what anyone's folder may hold; only the marker says ours."""
    mine = tmp_path / "mine"
    (mine / "disp").mkdir(parents=True)
    (mine / "stats.json").write_text("{}")
    (mine / "notes.txt").write_text("notes")
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", mine, "--overwrite")
    assert result.exit_code == 1 and "not an earlier recsm-run result" in result.output and f"rm -r {mine}" in result.output
    assert (mine / "notes.txt").read_text() == "notes"
    default = inputs / "sbs_recsm"  # the default output beside the video, of the same kind
    (default / "disp").mkdir(parents=True)
    (default / "stats.json").write_text("{}")
    (default / "notes.txt").write_text("notes")
    try:
        result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--overwrite")
        assert result.exit_code == 1 and (default / "notes.txt").read_text() == "notes"
    finally:
        shutil.rmtree(default)


@pytest.mark.slow
@pytest.mark.parametrize("extra, advice", [([], "rerun with --resume to continue"),
                                           (["--preview"], "cannot be continued"),])
def test_after_ctrl_c_the_advice_is_what_can_be_done(tiny_bundle, long_video, tmp_path, extra, advice):
    """Issue 48.11: --resume is advised only where it works; following the advice succeeds."""
    import signal
    import subprocess
    import time

    out = tmp_path / "out"
    child = cli_process([str(tiny_bundle.bundle), "--video", str(long_video), "--out", str(out), "--threads", "1", *extra],
                        stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "disp").is_dir() or len(list((out / "disp").iterdir())) < 3:
        assert child.poll() is None and time.time() < deadline
        time.sleep(0.01)
    child.send_signal(signal.SIGINT)
    _, stderr = child.communicate(timeout=60)
    assert child.returncode == 130 and advice in " ".join(stderr.split()), stderr
    if not extra:
        assert run(tiny_bundle.bundle, "--video", long_video, "--out", out, "--resume", "--threads", "1").exit_code == 0
    else:
        assert run(tiny_bundle.bundle, "--video", long_video, "--out", out, "--overwrite", "--threads", "1", *extra).exit_code == 0


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="thread priorities are a POSIX notion")
@pytest.mark.parametrize("live", [False, True])
def test_a_files_reader_yields_the_cores_to_inference_and_a_cameras_keeps_up(live, tmp_path):
    """On two cores the model's thread pool fills, decoding at normal priority stalls the whole pool: a file's or
    bag's reader runs at the lowest priority; a live camera's must keep its newest frame fresh, so it keeps its own."""
    from types import SimpleNamespace

    from recsm_export.stream.reader import FrameReader
    from recsm_export.stream.source import EVERY_FRAME, NEWEST_FRAME, FrameRecord, StereoSource

    seen = []

    class Recording(StereoSource):
        def __iter__(self):
            seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
            yield FrameRecord(0, np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.uint8))

    source = Recording()
    source.delivery = NEWEST_FRAME if live else EVERY_FRAME
    reader = FrameReader(source, SimpleNamespace(max_frames=None, calibration=None, queue_size=2), 0)
    reader.start()
    reader.join(10)
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    assert seen == [own if live else 19]


SMALL_BUNDLE = Path(__file__).parent / "data" / "small-bundle"


def test_image_folders_pair_left_and_right_by_name_and_say_which_had_no_partner(inputs, clip, tmp_path):
    """Issue 56.1: right/ without 000001.png: frames 2 and 3 are stepped beside their own right view, never the
    next one, and the left image without a partner is named (exit 3)."""
    folders = tmp_path / "folders"
    shutil.copytree(inputs / "folders", folders)
    (folders / "right" / "000001.png").unlink()
    out = tmp_path / "out"
    result = run(SMALL_BUNDLE, "--video", folders, "--out", out, "--npy", "--threads", "1", "--gt", folders / "disp")
    assert result.exit_code == 3, result.output
    assert "left/ 000001.png: no image of the same name in right/" in " ".join(result.output.split()), result.output
    runner = StreamRunner.open(SMALL_BUNDLE, threads=1)
    for written, frame in enumerate((0, 2, 3)):
        np.testing.assert_allclose(np.load(out / "npy" / f"{written:06d}.npy"), runner.step(clip.left[frame], clip.right[frame]),
                                   atol=1e-4)
    stats = json.loads((out / "stats.json").read_text())
    assert [row["name"] for row in stats["metrics"]["per_frame"]] == ["000000", "000002", "000003"]  # its own truth


def _resume_fields(out):
    with np.load(out / ".recsm-resume.npz") as data:
        return {key: data[key] for key in data.files}


def _edited(fields, key, change):
    return {**fields, key: change(fields[key])}


def _counters(change):
    return lambda value: np.array(json.dumps(change(json.loads(str(value)))))


@pytest.mark.parametrize("edit", [
    lambda f: _edited(f, "next_frame", lambda v: np.int64(10_000)),                                   # past the end
    lambda f: _edited(f, "next_frame", lambda v: np.int64(1)),                                        # one back
    lambda f: _edited(f, "next_frame", lambda v: np.int64(3)),                                        # one ahead
    lambda f: _edited(f, "state", np.zeros_like),                                                     # the state zeroed
    lambda f: _edited(f, "counters", _counters(lambda c: {**c, "frames": c["frames"] + 5})),
    lambda f: _edited(f, "counters", _counters(lambda c: {**c, "since_keyframe": c["since_keyframe"] + 1000})),
    lambda f: _edited(f, "counters", _counters(lambda c: {**c, "baseline_confidence": 0.0})),
    lambda f: _edited(f, "kept_density", lambda v: np.array(json.dumps([1.0] * len(json.loads(str(v)))))),
    lambda f: _edited(f, "scorer_rows", lambda v: np.array(json.dumps(json.loads(str(v))[:-1]))),
], ids=["next-frame-past-the-end", "next-frame-back", "next-frame-ahead", "state-zeroed", "frames-counted-5-more",
        "since-keyframe", "baseline-confidence", "kept-densities", "scorer-rows-short"])
def test_a_hand_edited_resume_file_is_refused_in_one_line_and_nothing_changes(inputs, tmp_path, edit):
    """Issue 56.2 and 56.3: the resume file's digest covers every field, so an edit of any is refused."""
    from .confidence_bundle import confidence_bundle

    bundle = confidence_bundle(tmp_path / "bundle")
    video, gt, out = inputs / "sbs.mkv", inputs / "folders" / "disp", tmp_path / "out"
    options = dict(gt_dir=gt, write_confidence=True, min_confidence=0.55)
    _interrupted_run(bundle, video, out, 2, **options)
    np.savez(out / ".recsm-resume.npz", **edit(_resume_fields(out)))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    result = run(bundle, "--video", video, "--out", out, "--gt", gt, "--confidence", "--min-confidence", "0.55", "--threads", "1",
                 "--resume")
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: --resume:") and "Traceback" not in result.output, result.output
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_resume_point_that_disagrees_with_the_files_on_disk_is_refused(inputs, tmp_path):
    """Issue 56.2: a resume file whose digest is whole but whose frame count is not the folder's (copied from a run
    that got further, or resealed after an edit) is refused, naming what disagrees."""
    from recsm_export.stream.resume import sealed

    video = inputs / "sbs.mkv"
    further, behind = tmp_path / "further", tmp_path / "behind"
    _interrupted_run(SMALL_BUNDLE, video, further, 3)
    _interrupted_run(SMALL_BUNDLE, video, behind, 1)
    shutil.copy(further / ".recsm-resume.npz", behind / ".recsm-resume.npz")
    result = run(SMALL_BUNDLE, "--video", video, "--out", behind, "--threads", "1", "--resume")
    assert result.exit_code == 1 and "000001.png and 1 other file(s) of the frames before it are missing" in result.output, result.output
    fields = _resume_fields(further)
    fields.pop("digest")
    np.savez(further / ".recsm-resume.npz", **sealed({**fields, "next_frame": np.int64(10_000)}))
    result = run(SMALL_BUNDLE, "--video", video, "--out", further, "--threads", "1", "--resume")
    assert result.exit_code == 1 and "continues at frame 10000, its runner has stepped 3" in result.output, result.output


def _two_part_video(path, first, then, frames=(5, 6)):
    """An MPEG-TS recording whose resolution changes: `first` (w, h) for frames[0] frames, then `then`."""
    parts = [_video(path.with_name(f"{path.stem}-{i}.ts"), n, size=size, fourcc="mpg2")
             for i, (n, size) in enumerate(zip(frames, (first, then)))]
    path.write_bytes(b"".join(part.read_bytes() for part in parts))
    return path


def test_a_right_video_that_changes_resolution_stops_at_the_first_changed_frame(tmp_path):
    """Issue 56.4: OpenCV hands the 96x48 frames back at 128x64; the packets' own headers say the size changed, so
    the run stops there (exit 3) with every frame before it written."""
    left = _video(tmp_path / "left.mkv", 11)
    right = _two_part_video(tmp_path / "right.ts", (128, 64), (96, 48))
    out = tmp_path / "out"
    result = run(SMALL_BUNDLE, "--video", left, "--right", right, "--out", out, "--threads", "1")
    assert result.exit_code == 3, result.output
    assert "right.ts: frame 5 is 96x48, frame 0 was 128x64: the video changed resolution" in " ".join(result.output.split())
    assert sorted(p.name for p in (out / "disp").iterdir()) == [f"{i:06d}.png" for i in range(5)]
    assert json.loads((out / "stats.json").read_text())["frames"] == 5


def test_a_resume_after_the_last_frames_resume_point_reports_what_the_whole_run_does(inputs, tmp_path):
    """Issue 56.11: killed after the last frame's resume point, the resume computes no frame; its stats.json still
    gives the runner's last photometric error, as the uninterrupted run's does."""
    video, whole, out = inputs / "sbs.mkv", tmp_path / "whole", tmp_path / "out"
    assert run(SMALL_BUNDLE, "--video", video, "--out", whole, "--threads", "1").exit_code == 0
    _interrupted_run(SMALL_BUNDLE, video, out, 4)  # the clip's last frame
    result = run(SMALL_BUNDLE, "--video", video, "--out", out, "--threads", "1", "--resume")
    assert result.exit_code == 0, result.output
    expected = json.loads((whole / "stats.json").read_text())["runner"]["last_photometric_error"]
    resumed = json.loads((out / "stats.json").read_text())["runner"]["last_photometric_error"]
    assert expected is not None and resumed == pytest.approx(expected)


def test_an_unknown_provider_is_a_usage_error(inputs, tmp_path):
    """Issue 56.12: a bad value of --providers is typer's usage error (exit 2), before anything is read or written."""
    result = run(SMALL_BUNDLE, "--video", inputs / "sbs.mkv", "--out", tmp_path / "out", "--providers", "bogus")
    assert result.exit_code == 2 and "--providers" in result.output and "bogus" in result.output, result.output
    assert not (tmp_path / "out").exists()


def test_resume_with_a_preview_is_refused_before_anything_is_decoded_or_a_session_made(inputs, tmp_path, monkeypatch):
    """Issue 54.3: what the command alone says cannot be continued is refused first: no frame decoded, no session."""
    import cv2

    import recsm_export.runtime.runner as runner_module

    def never(*args, **kwargs):
        raise AssertionError("decoded or opened before the refusal")

    monkeypatch.setattr(cv2, "VideoCapture", never)
    monkeypatch.setattr(runner_module.StreamRunner, "open", classmethod(never))
    out = tmp_path / "out"
    result = run(SMALL_BUNDLE, "--video", inputs / "sbs.mkv", "--out", out, "--resume", "--preview")
    assert result.exit_code == 1 and "cannot be continued" in result.output and "--preview" in result.output, result.output
    assert not out.exists()
