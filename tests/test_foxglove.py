"""recsm-run --foxglove against a real Foxglove client: Foxglove's own client library (npm @foxglove/ws-protocol over
ws, tests/foxglove_client/client.js) connects to the run's server, subscribes to every channel and decodes each
message with the protobuf schema the server advertises. The left image, the confidence and the point cloud decoded are
the run's own; a client that subscribes and then never reads does not slow the run.

Skipped, with the reason, where node or the client's npm packages (npm install --prefix tests/foxglove_client) or a
python with foxglove-sdk are missing.
"""

import base64
import json
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from recsm.data.synthetic import generate_clip
from recsm_export.runtime.depth import valid_disparity

from .foxglove_viewer import free_port, viewer, why_no_viewer
from .ros2_env import ROOT, environment, foxglove_python

SMALL_BUNDLE = ROOT / "tests" / "data" / "small-bundle"
PYTHON, WHY = foxglove_python()
if why_no_viewer():
    PYTHON, WHY = None, why_no_viewer()
pytestmark = pytest.mark.skipif(PYTHON is None, reason=WHY)
RUN = "import sys; from recsm_export.cli.run import main; main()"


def frames_folder(root: Path, frames: int) -> tuple[Path, object]:
    clip = generate_clip(5, 64, 128, frames)
    for side in ("left", "right"):
        (root / "frames" / side).mkdir(parents=True, exist_ok=True)
        for i, image in enumerate(getattr(clip, side)):
            cv2.imwrite(str(root / "frames" / side / f"{i:06d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    (root / "calib.json").write_text(json.dumps({"fx": 100.0, "baseline": 0.1}))
    return root / "frames", clip


def recsm_run(bundle: Path, frames: Path, out: Path, *options) -> dict:
    run = subprocess.run([PYTHON, "-c", RUN, str(bundle), "--video", str(frames), "--out", str(out), "--providers", "cpu",
                          "--threads", "1", *options], env=environment(), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    return json.loads((out / "stats.json").read_text())


def test_a_foxglove_client_decodes_the_left_image_the_confidence_and_the_point_cloud(tiny_bundle, tmp_path):
    frames, clip = frames_folder(tmp_path, 90)  # a viewer is sent at most 30 frames a second: enough of them to check
    port = free_port()
    client = viewer(port, tmp_path / "seen.json", 60)
    recsm_run(tiny_bundle.bundle, frames, tmp_path / "out", "--calib", str(tmp_path / "calib.json"), "--npy", "--confidence",
              "--foxglove", str(port))
    assert client.wait(90) == 0
    seen = json.loads((tmp_path / "seen.json").read_text())
    assert {t: seen[t]["schema"] for t in seen} == {"/recsm/left": "foxglove.RawImage", "/recsm/disparity": "foxglove.RawImage",
                                                     "/recsm/confidence": "foxglove.RawImage", "/recsm/points": "foxglove.PointCloud"}
    assert all(seen[t]["count"] >= 5 for t in seen), {t: seen[t]["count"] for t in seen}

    def when(message):
        return (message["timestamp"]["seconds"], message["timestamp"]["nanos"])

    by_time = {t: {when(m): m for m in seen[t]["messages"]} for t in seen}
    checked = 0
    for stamp, left in by_time["/recsm/left"].items():
        if stamp not in by_time["/recsm/confidence"] or stamp not in by_time["/recsm/points"]:
            continue
        pixels = np.frombuffer(base64.b64decode(left["data"]), np.uint8).reshape(left["height"], left["width"], 3)
        index = next(i for i in range(len(clip)) if np.array_equal(clip.left[i], pixels))  # a frame of the clip, whole
        confidence = np.load(tmp_path / "out" / "confidence" / f"{index:06d}.npy")
        grey = by_time["/recsm/confidence"][stamp]
        assert grey["encoding"] == "mono8" and (grey["width"], grey["height"]) == (128, 64)
        np.testing.assert_array_equal(np.frombuffer(base64.b64decode(grey["data"]), np.uint8).reshape(64, 128),
                                      np.rint(np.clip(confidence, 0, 1) * 255).astype(np.uint8))
        cloud = by_time["/recsm/points"][stamp]
        disparity = np.load(tmp_path / "out" / "npy" / f"{index:06d}.npy")
        assert cloud["pointStride"] == 16 and [f["name"] for f in cloud["fields"]][:3] == ["x", "y", "z"]
        rows = np.frombuffer(base64.b64decode(cloud["data"]), np.dtype([("xyz", "<f4", 3), ("rgba", "u1", 4)]))
        assert len(rows) == int(valid_disparity(disparity).sum())
        assert np.all(rows["xyz"][:, 2] > 0)
        checked += 1
    assert checked >= 5


def test_a_client_that_never_reads_does_not_slow_the_run(tmp_path):
    frames, _ = frames_folder(tmp_path, 800)  # long enough that the server's start and its bounded stop are not the figure
    alone = recsm_run(SMALL_BUNDLE, frames, tmp_path / "alone", "--no-png", "--calib", str(tmp_path / "calib.json"))
    port = free_port()
    stalled = viewer(port, tmp_path / "stalled.json", 120, "--stall")
    watched = recsm_run(SMALL_BUNDLE, frames, tmp_path / "watched", "--no-png", "--calib", str(tmp_path / "calib.json"),
                        "--foxglove", str(port))
    stalled.kill()
    stalled.wait()
    print(f"fps alone {alone['fps']:.1f}, with a stalled Foxglove client {watched['fps']:.1f}")
    assert watched["frames"] == alone["frames"] == 800
    assert watched["fps"] > 0.7 * alone["fps"]  # within a shared machine's noise; a blocked pipeline would be far below
