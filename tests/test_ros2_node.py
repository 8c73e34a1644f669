"""recsm-ros2 on a real ROS 2 graph: the node in a process of its own, a separately written rclpy peer
(tests/ros2_peer.py: a camera publishing a generated clip's frames with CameraInfo, and a recorder of what the node
publishes) in another, over Fast DDS on loopback in a domain of the test's own.

The disparities the peer receives are recsm-run's on the same frames and bundle, bit for bit on the CPU; pixels
below min_confidence are exactly the invalid ones; points2 has one point per kept pixel with a depth; CompressedImage
input, a missing right frame, a change of resolution, no camera info and a peer faster than inference are each what
the README says. Skipped, with the reason, where no python with rclpy is found (tests/ros2_env.py says where it looks).
"""

import base64
import dataclasses
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from recsm.data.synthetic import generate_clip
from recsm_export.runtime.depth import valid_disparity
from recsm_export.runtime.runner_options import RunnerOptions
from recsm_export.stream.output_options import OutputOptions

from .foxglove_viewer import free_port, viewer, why_no_viewer
from .ros2_env import ROOT, environment, ros_environment, ros_python

SMALL_BUNDLE = ROOT / "tests" / "data" / "small-bundle"
PEER = ROOT / "tests" / "ros2_peer.py"
H, W = 64, 128
RIG = {"fx": 100.0, "cx": 63.5, "cy": 31.5, "baseline": 0.1, "width": W, "height": H}
NODE_START = "import sys; from recsm_export.cli.ros2 import main; main(sys.argv[1:])"

PYTHON, WHY = ros_python()
needs_ros = pytest.mark.skipif(PYTHON is None, reason=WHY)


@pytest.fixture(scope="module")
def clip():
    return generate_clip(31, H, W, 8)


class Graph:
    """The node and the peer on one ROS domain of their own."""

    def __init__(self, tmp_path: Path):
        self.tmp, self.env = tmp_path, ros_environment()
        self.node = None

    def start_node(self, bundle: Path, *parameters: str, extra=()):
        self.log = self.tmp / "node.log"
        args = [str(bundle), *extra, "--ros-args", *[x for p in parameters for x in ("-p", p)]]
        with open(self.log, "w") as log:
            self.node = subprocess.Popen([PYTHON, "-c", NODE_START, *args], cwd=self.tmp, env=self.env, stdout=log,
                                         stderr=subprocess.STDOUT)

    def run_peer(self, frames: dict, plan: list, **settings) -> dict:
        np.savez(self.tmp / "frames.npz", **frames)
        config = {"frames": str(self.tmp / "frames.npz"), "plan": plan, "rig": RIG, "transport": "raw", "encoding": "rgb8",
                  "qos": "sensor_data", "rate": 10, "lockstep": True, "settle_s": 1.0, **settings}
        (self.tmp / "plan.json").write_text(json.dumps(config))
        out = self.tmp / "peer.npz"
        peer = subprocess.run([PYTHON, str(PEER), str(self.tmp / "plan.json"), str(out)], env=self.env, capture_output=True,
                              text=True, timeout=180)
        assert peer.returncode == 0, peer.stderr[-3000:] + self.node_log()
        report = json.loads(out.with_suffix(".json").read_text())
        with np.load(out) as data:
            report["received"] = {key: data[key] for key in data.files}
        return report

    def stop_node(self, how=signal.SIGINT) -> str:
        self.node.send_signal(how)
        code = self.node.wait(30)
        text = self.node_log()
        assert code == 0, text
        assert "Traceback" not in text, text
        return text

    def node_log(self) -> str:
        return self.log.read_text() if self.log.exists() else ""

    def close(self):
        if self.node is not None and self.node.poll() is None:
            self.node.kill()
            self.node.wait()


@pytest.fixture()
def graph(tmp_path):
    g = Graph(tmp_path)
    yield g
    g.close()


def frames_and_plan(clip, skip_right=(), info=True, size_from=None, size=None):
    frames, plan = {}, []
    for i in range(len(clip)):
        left, right = clip.left[i], clip.right[i]
        if size_from is not None and i >= size_from:
            left, right = (cv2.resize(v, size, interpolation=cv2.INTER_AREA) for v in (left, right))
        frames[f"left_{i}"], frames[f"right_{i}"] = left, right
        plan.append({"left": f"left_{i}", "right": None if i in skip_right else f"right_{i}", "info": info})
    return frames, plan


def received(report: dict, name: str, stamp: int):
    return report["received"].get(f"{name}_{stamp}")


def status_of(log: str) -> dict:
    line = [l for l in log.splitlines() if "stopped: status:" in l][-1]
    numbers = re.search(r"(\d+) pairs in, (\d+) out, (\d+) dropped, unmatched left/right (\d+)/(\d+)", line).groups()
    latency = re.search(r"latency stamp to publish p50 ([\d.]+) / p99 ([\d.]+) ms", line)
    fps = float(re.search(r"([\d.]+) fps", line).group(1))
    return {"in": int(numbers[0]), "out": int(numbers[1]), "dropped": int(numbers[2]), "unmatched": (int(numbers[3]), int(numbers[4])),
            "latency_p50": float(latency.group(1)) if latency else None, "latency_p99": float(latency.group(2)) if latency else None,
            "fps": fps}


def recsm_run(bundle: Path, clip, out: Path, *options) -> Path:
    """recsm-run on the same frames (left/ and right/ PNG folders), in the node's python: the same ONNX Runtime."""
    for side in ("left", "right"):
        (out.parent / "frames" / side).mkdir(parents=True, exist_ok=True)
        for i, image in enumerate(getattr(clip, side)):
            cv2.imwrite(str(out.parent / "frames" / side / f"{i:06d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    code = "import sys; from recsm_export.cli.run import main; sys.argv[1:] = sys.argv[1:]; main()"
    run = subprocess.run([PYTHON, "-c", code, str(bundle), "--video", str(out.parent / "frames"), "--out", str(out), "--npy",
                          "--no-png", "--providers", "cpu", "--threads", "1", *options], env=environment(), capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    return out


@needs_ros
def test_the_node_publishes_recsm_runs_disparities_with_confidence_depth_and_points(graph, tiny_bundle, clip, tmp_path):
    bundle = tiny_bundle.bundle
    reference = recsm_run(bundle, clip, tmp_path / "run", "--confidence")
    disparities = [np.load(reference / "npy" / f"{i:06d}.npy") for i in range(len(clip))]
    confidences = [np.load(reference / "confidence" / f"{i:06d}.npy") for i in range(len(clip))]
    threshold = float(np.median(confidences[0]))  # about half the pixels kept
    graph.start_node(bundle, "providers:=cpu", "threads:=1", f"min_confidence:={threshold!r}", "qos:=reliable", "status_every:=4")
    report = graph.run_peer(*frames_and_plan(clip), qos="reliable")
    log = graph.stop_node(signal.SIGTERM)
    assert "CPUExecutionProvider" in log and "confidence yes" in log, log
    stamps = [s["stamp_ns"] for s in report["sent"]]
    for i, stamp in enumerate(stamps):
        published, confidence = received(report, "disparity", stamp), received(report, "confidence", stamp)
        assert published is not None, f"frame {i}: no disparity\n{log}"
        np.testing.assert_array_equal(confidence, confidences[i])  # the run's confidence, bit for bit
        kept = confidences[i] >= threshold
        assert 0 < kept.mean() < 1
        np.testing.assert_array_equal(published >= 0, kept)  # invalid (below min_disparity 0) exactly where not kept
        np.testing.assert_array_equal(published[kept], disparities[i][kept])  # bit for bit
        assert np.all(published[~kept] == -1.0)
        shown = np.where(kept, disparities[i], np.nan)
        depth = received(report, "depth", stamp)
        expected_depth = np.where(valid_disparity(shown), RIG["fx"] * RIG["baseline"] / np.where(valid_disparity(shown), shown, 1),
                                  np.nan).astype(np.float32)
        np.testing.assert_allclose(depth, expected_depth, rtol=1e-6, equal_nan=True)
        points = received(report, "points2", stamp)
        assert len(points) == int(valid_disparity(shown).sum())  # one point per kept pixel with a depth
        meta = report["meta"][str(stamp)]
        assert meta["f"] == pytest.approx(RIG["fx"]) and meta["t"] == pytest.approx(RIG["baseline"])
        assert meta["frame_id"] == "left_camera" and meta["min_disparity"] == 0.0
    status = status_of(log)
    assert status["out"] == len(clip) and status["dropped"] == 0 and status["unmatched"] == (0, 0)


@needs_ros
def test_parameters_set_on_a_running_node_take_effect_or_are_refused_with_their_reason(graph, tiny_bundle, clip, tmp_path):
    reference = recsm_run(tiny_bundle.bundle, clip, tmp_path / "run", "--confidence")
    disparities = [np.load(reference / "npy" / f"{i:06d}.npy") for i in range(len(clip))]
    confidences = [np.load(reference / "confidence" / f"{i:06d}.npy") for i in range(len(clip))]
    threshold = float(np.median(confidences[3]))
    graph.start_node(tiny_bundle.bundle, "providers:=cpu", "threads:=1", "qos:=reliable")
    frames, plan = frames_and_plan(clip)
    plan[0]["describe_parameters"] = ["k", "min_confidence"]
    plan[0]["get_parameters"] = ["k", "providers", "threads"]
    plan[3]["set_parameters"] = {"min_confidence": threshold}  # another rclpy process's set_parameters, while it runs
    plan[5]["set_parameters"] = {"min_confidence": 2.0, "fit": "scale"}  # out of range; read at start only
    plan[5]["get_parameters"] = ["min_confidence"]
    report = graph.run_peer(frames, plan, qos="reliable")
    log = graph.stop_node()
    declared, answers = report["parameters"][:5], report["parameters"][5:]
    # each parameter is the field that declares it: recsm-run's RunnerOptions.k, OutputOptions.min_confidence
    help_of = {f.name: f.metadata["help"] for f in dataclasses.fields(RunnerOptions) + dataclasses.fields(OutputOptions)}
    assert declared[:2] == [
        {"frame": 0, "describe": "k", "type": "NOT_SET", "description": help_of["k"],
         "constraints": "an integer, >= 1, or not set", "dynamic_typing": True},
        {"frame": 0, "describe": "min_confidence", "type": "DOUBLE", "description": help_of["min_confidence"],
         "constraints": "0..1", "dynamic_typing": True}]
    assert declared[2:] == [{"frame": 0, "get": "k", "value": None},  # RunnerOptions' None: declared, not set
                            {"frame": 0, "get": "providers", "value": "cpu"}, {"frame": 0, "get": "threads", "value": 1}]
    assert answers[0] == {"frame": 3, "set": "min_confidence", "value": threshold, "successful": True, "reason": ""}
    assert answers[1]["successful"] is False and answers[1]["reason"] == "min_confidence must be a number in 0..1, got 2.0"
    assert answers[2]["successful"] is False and answers[2]["reason"] == ("fit is read when the node starts: restart the node "
                                                                           "to change it")
    assert answers[3] == {"frame": 5, "get": "min_confidence", "value": threshold}  # the old value stands
    stamps = [s["stamp_ns"] for s in report["sent"]]
    for i, stamp in enumerate(stamps):
        published = received(report, "disparity", stamp)
        assert published is not None, f"frame {i}: no disparity\n{log}"  # after the refusals too: the node runs on
        if i < 3:  # min_confidence 0: every pixel kept
            np.testing.assert_array_equal(published, disparities[i])
            continue
        kept = confidences[i] >= threshold
        assert 0 < kept.mean() < 1
        np.testing.assert_array_equal(published >= 0, kept)  # invalid (below min_disparity) exactly where not kept
        np.testing.assert_array_equal(published[kept], disparities[i][kept])
    assert log.count("parameters now: min_confidence") == 1, log
    assert status_of(log)["out"] == len(clip)


@needs_ros
def test_a_stamp_gap_and_stamps_going_back_each_reset_the_state_once_and_say_so_once(graph, tiny_bundle, clip, tmp_path):
    bundle = tiny_bundle.bundle
    segments = ((0, 3), (3, 6), (6, 8))  # frames 3-5 stamped 3 s late (a gap); frames 6-7 on time again (back 3 s)
    fresh = {}
    for start, stop in segments:  # recsm-run on each segment alone: a new stream from its first frame
        part = SimpleNamespace(left=clip.left[start:stop], right=clip.right[start:stop])
        out = recsm_run(bundle, part, tmp_path / f"from{start}" / "run")
        fresh.update({start + i: np.load(out / "npy" / f"{i:06d}.npy") for i in range(stop - start)})
    whole = recsm_run(bundle, clip, tmp_path / "whole" / "run")
    carried = np.load(whole / "npy" / "000003.npy")
    assert not np.array_equal(carried, fresh[3])  # the state carried over is seen in the disparity: a reset shows
    graph.start_node(bundle, "providers:=cpu", "threads:=1", "qos:=reliable")
    frames, plan = frames_and_plan(clip)
    for i in range(3, 6):
        plan[i]["shift_ns"] = 3_000_000_000
    report = graph.run_peer(frames, plan, qos="reliable")
    log = graph.stop_node()
    stamps = [s["stamp_ns"] for s in report["sent"]]
    for i, stamp in enumerate(stamps):
        np.testing.assert_array_equal(received(report, "disparity", stamp), fresh[i], err_msg=f"frame {i}\n{log}")
    resets = [line for line in log.splitlines() if "state reset:" in line]
    assert len(resets) == 2, log
    assert re.search(r"state reset: 3\.\d{3} s between two stamps \(max_stamp_gap 1 s\)", resets[0]), resets
    assert re.search(r"state reset: the stamps went back in time by 2\.\d{3} s", resets[1]), resets
    assert status_of(log)["out"] == len(clip)


def test_the_stamps_of_dropped_pairs_count_so_a_slow_node_sees_one_stream():
    """No ROS here: the continuity alone, fed as the subscriptions feed it (every pair formed) and as the loop steps
    (every third pair: a node three times slower than the camera, 1.2 s between the pairs it steps)."""
    from recsm_export.ros2.continuity import StampContinuity, StreamContinuity
    from recsm_export.stream.source import FrameRecord

    stamps, stepped = StampContinuity(max_gap_s=1.0), StreamContinuity()
    frame = np.zeros((4, 6, 3), np.uint8)
    times = [0.4 * i for i in range(12)] + [4.4 + 3.0 + 0.4 * i for i in range(6)] + [2.0 + 0.4 * i for i in range(6)]
    resets = []
    for i, t in enumerate(times):  # a stall of 3 s after pair 11, then stamps 7.4 s back after pair 17
        stream = stamps.arrived(int(t * 1e9))
        if i % 3 == 1:  # pairs 12 and 18, the first after each jump, are dropped: the next one stepped resets
            record = FrameRecord(i, frame, frame, stream=stream)
            reason = stepped.check(record, stamps)
            if reason is not None:
                resets.append((i, reason))
    assert resets == [(13, "3.000 s between two stamps (max_stamp_gap 1 s)"), (19, "the stamps went back in time by 7.400 s")]
    assert stepped.check(FrameRecord(24, np.zeros((5, 6, 3), np.uint8), frame, stream=stamps.stream), stamps) == (
        "the frames changed size from 6x4 to 6x5")


@needs_ros
@pytest.mark.skipif(bool(why_no_viewer()), reason=why_no_viewer() or "-")
def test_foxgloves_own_client_decodes_the_nodes_image_and_point_cloud(graph, tiny_bundle, clip, tmp_path):
    port = free_port()
    client = viewer(port, tmp_path / "seen.json", 60)
    graph.start_node(tiny_bundle.bundle, "providers:=cpu", "threads:=1", "qos:=reliable", extra=("--foxglove", str(port)))
    frames, plan = frames_and_plan(clip)
    report = graph.run_peer(frames, [plan[i % len(plan)] for i in range(24)], qos="reliable")
    log = graph.stop_node()
    assert client.wait(75) == 0, log  # 1: it never connected
    assert f"Foxglove live view on ws://127.0.0.1:{port}" in log, log
    seen = json.loads((tmp_path / "seen.json").read_text())
    assert {t: seen[t]["schema"] for t in seen} == {"/recsm/left": "foxglove.RawImage", "/recsm/disparity": "foxglove.RawImage",
                                                     "/recsm/confidence": "foxglove.RawImage", "/recsm/points": "foxglove.PointCloud"}
    sent = {s["stamp_ns"]: i % len(clip) for i, s in enumerate(report["sent"])}

    def stamp(message):
        return message["timestamp"]["seconds"] * 1_000_000_000 + message["timestamp"]["nanos"]

    clouds = {stamp(m): m for m in seen["/recsm/points"]["messages"]}
    checked = 0
    for left in seen["/recsm/left"]["messages"]:
        when = stamp(left)
        pixels = np.frombuffer(base64.b64decode(left["data"]), np.uint8).reshape(left["height"], left["width"], 3)
        np.testing.assert_array_equal(pixels, clip.left[sent[when]])  # the left image of the pair with that stamp, whole
        if when not in clouds:
            continue
        cloud = clouds[when]
        assert cloud["pointStride"] == 16 and [f["name"] for f in cloud["fields"]][:3] == ["x", "y", "z"]
        rows = np.frombuffer(base64.b64decode(cloud["data"]), np.dtype([("xyz", "<f4", 3), ("rgba", "u1", 4)]))
        points2 = received(report, "points2", when)  # what the node published on points2 for the same pair
        assert len(rows) == len(points2) == int(valid_disparity(received(report, "disparity", when)).sum()) > 0
        np.testing.assert_array_equal(rows["xyz"], np.stack([points2["x"], points2["y"], points2["z"]], axis=1))
        checked += 1
    assert checked >= 5, (checked, {t: seen[t]["count"] for t in seen}, log)


@needs_ros
def test_compressed_images_and_a_missing_right_frame(graph, clip):
    graph.start_node(SMALL_BUNDLE, "image_transport:=compressed", "providers:=cpu")
    report = graph.run_peer(*frames_and_plan(clip, skip_right=(2, 5)), transport="compressed")
    log = graph.stop_node()
    stamps = [s["stamp_ns"] for s in report["sent"]]
    got = [i for i, stamp in enumerate(stamps) if received(report, "disparity", stamp) is not None]
    assert got == [0, 1, 3, 4, 6, 7], log
    status = status_of(log)
    assert status["unmatched"] == (2, 0) and status["out"] == 6, log
    assert "image_rect/compressed" in log


@needs_ros
def test_a_change_of_resolution_resets_once_and_no_camera_info_gives_disparity_only(graph, clip):
    graph.start_node(SMALL_BUNDLE, "providers:=cpu")
    report = graph.run_peer(*frames_and_plan(clip, info=False, size_from=4, size=(96, 48)))
    log = graph.stop_node()
    stamps = [s["stamp_ns"] for s in report["sent"]]
    shapes = [received(report, "disparity", s).shape for s in stamps]
    assert shapes == [(H, W)] * 4 + [(48, 96)] * 4, log
    assert log.count("state reset:") == 1 and "changed size from 128x64 to 96x48" in log, log
    assert log.count("no camera info on left/camera_info, right/camera_info: publishing disparity only") == 1, log
    assert not any(key.startswith(("depth_", "points2_")) for key in report["received"])
    assert all(report["meta"][str(s)]["f"] == 0.0 and report["meta"][str(s)]["t"] == 0.0 for s in stamps)


@needs_ros
def test_a_peer_faster_than_inference_is_kept_up_with_by_dropping(graph, clip):
    frames, plan = frames_and_plan(clip)
    plan = [plan[i % len(plan)] for i in range(300)]  # as fast as the peer can send: far faster than the node steps
    graph.start_node(SMALL_BUNDLE, "providers:=cpu", "threads:=1")
    report = graph.run_peer(frames, plan, rate=0, lockstep=False, settle_s=2.0)
    log = graph.stop_node()
    status = status_of(log)
    assert status["dropped"] > 0 and status["out"] < 300, log
    assert status["in"] == status["out"] + status["dropped"], log
    assert status["latency_p99"] < 1000, log  # bounded: never a backlog behind the newest pair
    print(f"peer: 300 pairs in {report['seconds']:.2f} s; node: {status}")


@needs_ros
def test_a_bad_parameter_is_refused_with_its_reason(tmp_path):
    result = subprocess.run([PYTHON, "-c", NODE_START, str(SMALL_BUNDLE), "--ros-args", "-p", "min_confidence:=2.0"],
                            env=ros_environment(), capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert result.returncode == 1
    assert "error: parameter min_confidence: min_confidence must be a number in 0..1, got 2.0" in result.stderr
    assert "Traceback" not in result.stderr
    result = subprocess.run([PYTHON, "-c", NODE_START, str(tmp_path / "nothing"), "--ros-args", "-p", "providers:=cpu"],
                            env=ros_environment(), capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("error: "), result.stderr


def test_without_rclpy_the_command_names_what_to_install():
    missing = subprocess.run([sys.executable, "-c", "import rclpy"], capture_output=True).returncode != 0
    if not missing:
        pytest.skip("this python has rclpy")
    result = subprocess.run([sys.executable, "-c", NODE_START, str(SMALL_BUNDLE)], env=environment(), capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "recsm-deploy[ros2]" in lines[0] and "source" in lines[0], result.stderr
