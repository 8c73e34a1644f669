"""recsm-run --camera on a live stream without hardware: an HTTP MJPEG server on 127.0.0.1 (what many network
cameras serve) sends a generated side-by-side clip at 30 fps, started and stopped by the test. A runner slower
than the camera drops frames instead of queueing them: the latency stays under two step times, memory flat,
and SIGINT leaves every output whole."""

import http.server
import json
import resource
import signal
import socketserver
import subprocess
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from recsm_export.files.disparity_io import read_kitti_png
from recsm.data.synthetic import generate_clip
from recsm_export.runtime import StreamRunner
from recsm_export.stream.job import RunOptions, run_stream
from recsm_export.stream.live_camera import LiveCamera

from .processes import cli_process

BUNDLE = Path(__file__).parent / "data" / "small-bundle"
CAMERA_FPS = 30.0


class MjpegCamera:
    """A network camera: side-by-side JPEG frames as multipart/x-mixed-replace, at a fixed rate, for ever."""

    def __init__(self, frames: list[np.ndarray], fps: float = CAMERA_FPS, stall_after: int | None = None):
        """stall_after: after that many frames the camera goes silent (the connection open, nothing sent)."""
        jpegs = [cv2.imencode(".jpg", cv2.cvtColor(f, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
                 for f in frames]
        stopping = threading.Event()

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                start, index = time.perf_counter(), 0
                try:
                    while not stopping.is_set():
                        if stall_after is not None and index >= stall_after:
                            stopping.wait(0.05)
                            continue
                        jpeg = jpegs[index % len(jpegs)]
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(jpeg)
                                         + jpeg + b"\r\n")
                        index += 1
                        time.sleep(max(0.0, start + index / fps - time.perf_counter()))
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args):
                pass

        self.stopping = stopping
        self.server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/stream.mjpg"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.stopping.set()
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture(scope="module")
def camera():
    clip = generate_clip(41, 64, 128, 8)
    server = MjpegCamera([np.concatenate([l, r], axis=1) for l, r in zip(clip.left, clip.right)])
    yield server
    server.stop()


class SlowRunner:
    """The bundle's runner, slowed to `step_s` a step: a model that cannot keep up with the camera."""

    def __init__(self, step_s: float):
        self.runner, self.step_s, self.rss_mb, self.seconds = StreamRunner.open(BUNDLE, threads=1), step_s, [], []

    def __getattr__(self, name):
        return getattr(self.runner, name)

    def step(self, left, right):
        started = time.perf_counter()
        time.sleep(self.step_s)
        self.rss_mb.append(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
        disparity = self.runner.step(left, right)
        self.seconds.append(time.perf_counter() - started)
        return disparity


def test_a_runner_slower_than_the_camera_steps_on_the_newest_frame_and_drops_the_rest(camera, tmp_path):
    step_s = 0.1  # 10 steps a second against 30 frames a second
    runner = SlowRunner(step_s)
    result = run_stream(runner, LiveCamera(camera.url), RunOptions(out=tmp_path / "out", max_frames=40))
    live = result.live
    assert result.exit_code == 0 and live["frames_stepped"] == 40 == len(list((tmp_path / "out" / "disp").iterdir()))
    assert live["frames_dropped"] > live["frames_stepped"]  # about two of every three
    assert live["frames_read"] >= live["frames_stepped"] + live["frames_dropped"]
    assert live["latency_ms"]["p99"] < 2 * 1000 * np.median(runner.seconds)  # the newest frame, never a backlog
    assert runner.rss_mb[-1] - runner.rss_mb[10] < 20  # frames are dropped, not held
    stats = json.loads((tmp_path / "out" / "stats.json").read_text())
    assert stats["source"] == "live camera" and stats["live"]["frames_dropped"] == live["frames_dropped"]


def test_sigint_ends_a_live_run_with_every_output_whole(camera, tmp_path):
    out = tmp_path / "out"
    child = cli_process([BUNDLE, "--camera", camera.url, "--out", out, "--npy", "--threads", "1"],
                        stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while not (out / "npy").is_dir() or len(list((out / "npy").glob("*.npy"))) < 10:
        assert child.poll() is None and time.time() < deadline, "the run ended before the interrupt"
        time.sleep(0.02)
    child.send_signal(signal.SIGINT)
    _, stderr = child.communicate(timeout=30)
    assert child.returncode == 130, stderr
    stats = json.loads((out / "stats.json").read_text())
    assert stats["interrupted"] == "SIGINT" and stats["live"]["frames_stepped"] == stats["frames"]
    pngs, arrays = sorted((out / "disp").iterdir()), sorted((out / "npy").iterdir())
    assert len(pngs) == len(arrays) == stats["frames"] >= 10
    for png, array in zip(pngs, arrays):
        assert png.stem == array.stem and read_kitti_png(png)[0].shape == (64, 128) and np.load(array).shape == (64, 128)
    assert not list(out.rglob(".*.partial*"))


def test_a_camera_that_cannot_be_opened_is_a_one_line_error():
    from recsm_export.stream.source import StreamError

    with pytest.raises(StreamError, match="--camera http://127.0.0.1:9/none: no frame from it"):
        with LiveCamera("http://127.0.0.1:9/none", open_timeout_s=2):
            pass


def test_a_camera_that_changes_resolution_stops_the_run_with_exit_3(tmp_path):
    """Issue 48.7: OpenCV scales every frame of a stream to its first size and reports that size; the JPEG packets
    keep their own, so the change is seen and the run stops there, the frames before it written."""
    big, small = generate_clip(43, 64, 128, 1), generate_clip(44, 48, 96, 1)
    frames = [np.concatenate([big.left[0], big.right[0]], axis=1)] * 10 + [np.concatenate([small.left[0], small.right[0]], axis=1)] * 400
    server = MjpegCamera(frames, fps=60)
    try:
        result = run_stream(StreamRunner.open(BUNDLE, threads=1), LiveCamera(server.url), RunOptions(out=tmp_path / "out", max_frames=200))
    finally:
        server.stop()
    assert result.exit_code == 3 and any("changed resolution" in p and "192x48" in p for p in result.problems), result.problems
    assert 1 <= result.frames <= 10  # the frames before the change, written


def test_ctrl_c_ends_a_run_whose_camera_stalled_within_a_second(tmp_path):
    """Issue 48.9: the main loop never waits on the reader for long, so a stop request acts at once."""
    clip = generate_clip(41, 64, 128, 8)
    server = MjpegCamera([np.concatenate([l, r], axis=1) for l, r in zip(clip.left, clip.right)], stall_after=30)  # 1 s
    out = tmp_path / "out"
    try:
        child = cli_process([BUNDLE, "--camera", server.url, "--out", out, "--threads", "1"], stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 60
        while not (out / "disp").is_dir() or not list((out / "disp").glob("*.png")):
            assert child.poll() is None and time.time() < deadline, "the run ended before the stall"
            time.sleep(0.02)
        time.sleep(2.0)  # the camera is silent now (its second of frames sent); the reader waits on it (10 s timeout)
        started = time.time()
        child.send_signal(signal.SIGINT)
        _, stderr = child.communicate(timeout=30)
        assert child.returncode == 130 and time.time() - started < 2.5, (time.time() - started, stderr)
    finally:
        server.stop()


def test_a_fifo_nobody_writes_to_is_refused_within_the_timeout_and_ctrl_c_ends_the_wait(tmp_path):
    """Issue 48.8: FFmpeg's open blocks on it before OpenCV's timeout applies; the open runs where both reach it."""
    import os

    fifo = tmp_path / "camera.fifo"
    os.mkfifo(fifo)
    started = time.time()
    with pytest.raises(Exception, match="no frame from it"):
        with LiveCamera(str(fifo), open_timeout_s=1):
            pass
    assert time.time() - started < 10
    # And the refused open leaves OpenCV usable in this process: an open still blocked in FFmpeg would hold its video
    # I/O lock, and the next VideoWriter would wait for ever (it did, in the next test file of the same worker).
    writer_made = threading.Event()
    threading.Thread(target=lambda: (cv2.VideoWriter(str(tmp_path / "after.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), 10, (64, 32)).release(),
                                     writer_made.set()), daemon=True).start()
    assert writer_made.wait(10), "a VideoWriter after the refused open never returned"
    child = cli_process([BUNDLE, "--camera", fifo, "--out", tmp_path / "out"], stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    started = time.time()
    child.send_signal(signal.SIGINT)
    child.communicate(timeout=30)
    assert child.returncode != 0 and time.time() - started < 3


def test_resume_of_a_live_camera_is_refused_in_one_line_before_the_camera_is_opened(tmp_path):
    from typer.testing import CliRunner

    from recsm_export.cli.run import app

    started = time.time()  # nothing listens at this address: opening it would take the 10 s timeout
    result = CliRunner().invoke(app, [str(BUNDLE), "--camera", "http://127.0.0.1:9/none", "--out", str(tmp_path / "out"), "--resume"])
    assert time.time() - started < 5
    assert result.exit_code == 1 and "a live camera cannot be continued" in result.output, result.output
    assert not (tmp_path / "out").exists()


def test_a_camera_read_through_ffmpeg_that_changes_resolution_names_the_change(tmp_path):
    """Issue 56.14: an MPEG-TS recording as the camera (OpenCV's FFmpeg reader hands every frame back at the first
    size): the packets say the size changed, and the run stops there naming it, instead of 'stopped delivering'."""
    parts = []
    for i, (frames, size) in enumerate(((5, (256, 64)), (6, (192, 48)))):
        path = tmp_path / f"part{i}.ts"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mpg2"), 10, size)
        for f in range(frames):
            writer.write(np.full((size[1], size[0], 3), 40 * f % 255, np.uint8))
        writer.release()
        parts.append(path.read_bytes())
    stream = tmp_path / "camera.ts"
    stream.write_bytes(b"".join(parts))
    result = run_stream(StreamRunner.open(BUNDLE, threads=1), LiveCamera(str(stream)), RunOptions(out=tmp_path / "out"))
    assert result.exit_code == 3, result.problems
    assert any("frame 5 of the camera is 192x48, frame 0 was 256x64: the camera changed resolution" in p for p in result.problems), \
        result.problems
