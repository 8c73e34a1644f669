"""recsm-ros2's frames per second and latency beside recsm-run's, on the same frames and bundle, in one run. Not a test:

    .venv-ros2/bin/python benchmarks/ros2_node_throughput.py bundle/ [--video artifacts/sample/stereo.mkv]
        [--frames 60] [--rounds 5] [--offer 1.5] [--out artifacts/ros2-node.md]

Run it with a python that has rclpy (the PyPI Jazzy wheels' venv, or a sourced ROS 2): the node, the camera peer and
recsm-run all run in it, so they share one ONNX Runtime.

The frames: the video's, played forward and back (the scene never jumps) to --frames pairs. Each round runs the two
once, one after the other, the order alternating (this machine's speed drifts: every ratio is taken within its round,
and the summary is the median over rounds beside the best rate over the best):

- recsm-run: its job (`run_stream`, what the command runs) on those frames as a PNG folder, `--no-png`, in a process
  of its own; the times each frame was stepped;
- recsm-ros2: the node in a process of its own, fed by the camera peer (tests/ros2_peer.py, a separate rclpy process,
  Fast DDS on loopback in a ROS domain of the benchmark's own) with the same frames as `Image` + `CameraInfo` at
  sensor-data QoS (the node's default), OFFER times the best recsm-run rate so far: faster than inference, so the node
  always has a pair waiting and keeps the newest, as behind a camera. The peer records when each disparity arrived,
  and the node's rate is over those arrivals; it subscribes to the disparity alone (--consume all: to all four
  outputs, as RViz would, whose decoding then shares the cores), while the node builds and publishes all four
  (disparity, confidence, depth, points2) on every frame either way. Both run with examples/fastdds_large_images.xml (--fastdds-profile): with
  Fast DDS's defaults most camera-sized images are lost at sensor-data QoS.

Both rates leave out the first WARM_UP frames (the sessions' first runs, discovery); recsm-run's also its last TAIL,
stepped with no decoding beside them (stream_throughput.py). The node's latency is from the left image's stamp to the
disparity's arrival at the peer (>= stamp to publish) over the same frames; beside it the node's own stamp-to-publish
figures (its status line, all its frames). recsm-run reads a file ahead of the runner: a stamp-to-output latency means
nothing there, so its time per frame (one step to the next) stands beside it, the least a live frame could take.

The node's overhead is 1 - (node frames/s) / (recsm-run frames/s), the median over rounds. The table goes to --out,
written whole.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)
from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically
from stream_throughput import TAIL, WARM_UP, portable, read_all, steady_fps  # recsm-run's rate, measured as there

ROOT = Path(__file__).resolve().parents[1]
PEER = ROOT / "tests" / "ros2_peer.py"
FASTDDS_PROFILE = ROOT / "examples" / "fastdds_large_images.xml"
BUDGET = 0.05  # the node's overhead the issue allows
RIG = {"fx": 721.5, "baseline": 0.54}  # KITTI's, for the peer's CameraInfo: the node makes and sends depth and points2


def percentiles(values) -> dict:
    return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99))}


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def environment(**extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra)
    return env


# --- recsm-run ----------------------------------------------------------------------------------------------------
def recsm_run_child(bundle: str, frames: str, provider: str, threads: int, out: str) -> None:
    from recsm_export.runtime.runner_options import RunnerOptions
    from recsm_export.stream.job import RunOptions, open_runner, run_stream
    from recsm_export.stream.source_spec import SourceSpec, open_source

    runner = open_runner(Path(bundle), RunnerOptions(providers=(provider,), threads=threads))
    done = []
    with tempfile.TemporaryDirectory() as tmp:
        result = run_stream(runner, open_source(SourceSpec(video=frames)), RunOptions(out=Path(tmp) / "out", write_png=False),
                            progress=lambda count, fps: done.append(time.perf_counter()))
    if result.problems:
        raise SystemExit(f"{frames}: {'; '.join(result.problems)}")
    Path(out).write_text(json_text({"done": done, "provider": runner.stats.provider, "k": runner.k}))


def recsm_run(args, work: Path) -> dict:
    out = work / "recsm-run.json"
    before = children_cpu_s()
    subprocess.run([sys.executable, __file__, "--recsm-run-child", str(args.bundle), str(work / "frames"), args.provider,
                    str(args.threads), str(out)], check=True, env=environment())
    cpu = children_cpu_s() - before
    result = json.loads(out.read_text())
    done = result["done"]
    per_frame_ms = np.diff(done[WARM_UP - 1:len(done) - TAIL]) * 1e3
    return {"fps": steady_fps(done, TAIL), "frames": len(done), "frame_ms": percentiles(per_frame_ms), "cpu_s": cpu,
            "provider": result["provider"], "k": result["k"]}


# --- the node and its camera peer ---------------------------------------------------------------------------------
def ros_environment(profile: str) -> dict:
    extra = {"FASTRTPS_DEFAULT_PROFILES_FILE": str(Path(profile).resolve())} if profile != "none" else {}
    return environment(ROS_DOMAIN_ID=str(150 + os.getpid() % 80), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                       RCUTILS_COLORIZED_OUTPUT="0", PYTHONUNBUFFERED="1", **extra)


STATUS = re.compile(r"stopped: status: (\d+) pairs in, (\d+) out, (\d+) dropped, unmatched left/right (\d+)/(\d+), (\d+) keyframe")
LATENCY = re.compile(r"latency stamp to publish p50 ([\d.]+) / p99 ([\d.]+) ms")


def node_round(args, work: Path, order: list[int], size: tuple[int, int], rate: float) -> dict:
    env = ros_environment(args.fastdds_profile)
    log_path = work / "node.log"
    with open(log_path, "w") as log:
        node = subprocess.Popen([sys.executable, "-m", "recsm_export.cli.ros2", str(args.bundle), "--ros-args",
                                 "-p", f"providers:={args.provider}", "-p", f"threads:={args.threads}", "-p", "status_every:=0"],
                                env=env, stdout=log, stderr=subprocess.STDOUT)
    pairs = int(round(len(order) * args.offer))  # the node steps about as many as recsm-run does
    try:
        h, w = size
        plan = {"frames": str(work / "frames.npz"), "rig": {**RIG, "cx": (w - 1) / 2, "cy": (h - 1) / 2, "width": w, "height": h},
                "plan": [{"left": f"left_{order[i % len(order)]}", "right": f"right_{order[i % len(order)]}", "info": True}
                         for i in range(pairs)],
                "transport": "raw", "encoding": "rgb8", "qos": "sensor_data", "rate": rate, "lockstep": False,
                "settle_s": 3.0, "keep": False, "subscribe": ["disparity"] if args.consume == "disparity" else
                ["disparity", "confidence", "depth", "points2"]}
        (work / "plan.json").write_text(json_text(plan))
        before = children_cpu_s()
        peer = subprocess.run([sys.executable, str(PEER), str(work / "plan.json"), str(work / "peer.npz")], env=env,
                              capture_output=True, text=True, timeout=1200)
        peer_cpu = children_cpu_s() - before
        if peer.returncode != 0:
            raise SystemExit(f"the peer failed:\n{peer.stderr[-2000:]}\n{log_path.read_text()[-2000:]}")
        node.send_signal(signal.SIGINT)
        code = node.wait(60)
        node_cpu = children_cpu_s() - before - peer_cpu
    finally:
        if node.poll() is None:
            node.kill()
            node.wait()
    text = log_path.read_text()
    status = STATUS.search(text)
    if code != 0 or status is None:
        raise SystemExit(f"the node ended with {code}:\n{text[-3000:]}")
    report = json.loads((work / "peer.json").read_text())
    if len(report["meta"]) < WARM_UP + 4:
        raise SystemExit(f"the peer received {len(report['meta'])} disparities of {pairs} pairs offered:\n{text[-3000:]}")
    sent = [s["sent_ns"] / 1e9 for s in report["sent"]]
    offered_fps = (len(sent) - 1) / (sent[-1] - sent[0])
    arrivals = sorted((m["received_ns"], int(stamp)) for stamp, m in report["meta"].items())
    done = [received / 1e9 for received, _ in arrivals]
    latency_ms = [(received - stamp) / 1e6 for received, stamp in arrivals[WARM_UP:]]
    own = LATENCY.search(text)
    pairs_in, out, dropped, unmatched_left, unmatched_right, keyframes = map(int, status.groups())
    return {"fps": steady_fps(done, 0), "stepped": out, "received": len(done), "offered": pairs, "asked_fps": rate,
            "offered_fps": offered_fps,
            "pairs_in": pairs_in, "dropped": dropped, "unmatched": [unmatched_left, unmatched_right], "keyframes": keyframes,
            "resets": text.count("state reset:"), "latency_ms": percentiles(latency_ms),
            "own_latency_ms": {"p50": float(own.group(1)), "p99": float(own.group(2))} if own else None,
            "cpu_s": node_cpu, "peer_cpu_s": peer_cpu,
            "chosen": next((line.split("]: ", 1)[-1] for line in text.splitlines() if "]: bundle " in line), "")}


# --- the frames -----------------------------------------------------------------------------------------------------
def forward_and_back(count: int, length: int) -> list[int]:
    cycle = list(range(count)) + list(range(count - 2, 0, -1))
    return [cycle[i % len(cycle)] for i in range(length)]


def write_frames(work: Path, frames: list, order: list[int]) -> None:
    """The peer's frames (each distinct one once) and recsm-run's (the sequence, lossless PNGs)."""
    np.savez(work / "frames.npz", **{f"{side}_{i}": pair[s] for i, pair in enumerate(frames) for s, side in enumerate(("left", "right"))})
    for s, side in enumerate(("left", "right")):
        (work / "frames" / side).mkdir(parents=True)
        for position, index in enumerate(order):
            cv2.imwrite(str(work / "frames" / side / f"{position:06d}.png"), cv2.cvtColor(frames[index][s], cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_PNG_COMPRESSION, 1])


# --- the report ---------------------------------------------------------------------------------------------------
def report(args, rounds: list[dict], size, distinct: int, length: int) -> tuple[str, dict]:
    runs, nodes = [r["recsm_run"] for r in rounds], [r["node"] for r in rounds]
    ratios = [r["node"]["fps"] / r["recsm_run"]["fps"] for r in rounds]
    ratio, best = float(np.median(ratios)), max(n["fps"] for n in nodes) / max(r["fps"] for r in runs)
    overhead = 1 - ratio

    def median(values):
        return float(np.median(list(values)))

    def spread(values):
        values = list(values)
        return f"{median(values):.3f} ({min(values):.3f}-{max(values):.3f})"

    h, w = size
    shape = json.loads((args.bundle / "manifest.json").read_text())["input"]
    node_fps = median(n["fps"] for n in nodes)
    lines = [
        f"recsm-ros2 beside recsm-run: {cpu_name()}, {os.cpu_count()} cores, {runs[0]['provider']} (threads "
        f"{args.threads or 'default'}), K={runs[0]['k']}, bundle {portable(args.bundle)} ({shape['width']}x{shape['height']}), frames of {w}x{h} "
        f"({'padded' if (w, h) != (shape['width'], shape['height']) else 'its size'}): the {distinct} of "
        f"{portable(args.video)} forward and back to {length}; {len(rounds)} rounds, the order alternating; Fast DDS "
        f"profile {args.fastdds_profile}.",
        "",
        f"    .venv-ros2/bin/python benchmarks/ros2_node_throughput.py {portable(args.bundle)} --video "
        f"{portable(args.video)} --frames {length} --rounds {len(rounds)} --offer {args.offer:g} --consume {args.consume}",
        "",
        "| | frames/s, median of rounds (range) | per frame, ms p50 / p99 | latency, ms p50 / p99 |",
        "|---|---:|---:|---:|",
        f"| recsm-run --no-png | {spread(r['fps'] for r in runs)} | {median(r['frame_ms']['p50'] for r in runs):.0f} / "
        f"{median(r['frame_ms']['p99'] for r in runs):.0f} (one step to the next) | - (a file, read ahead) |",
        f"| recsm-ros2, publishing disparity, confidence, depth and points2 to a subscriber | {spread(n['fps'] for n in nodes)} "
        f"| {1e3 / node_fps:.0f} (1 / rate) | {median(n['latency_ms']['p50'] for n in nodes):.0f} / "
        f"{median(n['latency_ms']['p99'] for n in nodes):.0f} (stamp to arrival) |",
        "",
        "| node / recsm-run | |",
        "|---|---:|",
        f"| frames/s ratio, median of the rounds' (range) | {ratio:.3f} ({min(ratios):.3f}-{max(ratios):.3f}) |",
        f"| best node rate / best recsm-run rate | {best:.3f} |",
        f"| the node's overhead, 1 - median ratio (budget {100 * BUDGET:.0f} %) | {100 * overhead:.1f} % "
        f"({'within' if overhead <= BUDGET else 'over'}) |",
        "",
        "| round | first | recsm-run frames/s | node frames/s | ratio | pairs a second: asked / offered | pairs in / stepped / "
        "dropped | unmatched left/right | resets / keyframes | node's own latency, stamp to publish, ms p50 / p99 (all "
        "frames) | CPU s, start included: recsm-run / node / peer |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for i, r in enumerate(rounds):
        n, own = r["node"], r["node"]["own_latency_ms"]
        own_text = f"{own['p50']:.0f} / {own['p99']:.0f}" if own else "n/a"
        lines.append(f"| {i + 1} | {r['first']} | {r['recsm_run']['fps']:.3f} | {n['fps']:.3f} | {n['fps'] / r['recsm_run']['fps']:.3f} "
                     f"| {n['asked_fps']:.2f} / {n['offered_fps']:.2f} | {n['pairs_in']} / {n['stepped']} / {n['dropped']} "
                     f"| {n['unmatched'][0]}/{n['unmatched'][1]} | {n['resets']} / {n['keyframes']} | {own_text} "
                     f"| {r['recsm_run']['cpu_s']:.1f} / {n['cpu_s']:.1f} / {n['peer_cpu_s']:.1f} |")
    lines += [
        "",
        f"The node: {nodes[0]['chosen'].replace(str(args.bundle), portable(args.bundle))}.",
        "",
        "What is compared, and why. recsm-run runs `--no-png`: none of its outputs is the node's (files written on a "
        "writer thread against messages on a graph), so the fair line is recsm-run writing nothing, and the node is "
        "charged with everything it adds to the same inference: taking the pairs off DDS and converting them, building "
        "the four messages (the disparity, confidence and depth images and the point cloud of every kept pixel, from "
        "the peer's CameraInfo) and publishing them, over DDS to another process on the same machine. Both see the "
        "same frames in "
        "the same order: recsm-run decodes them from lossless PNGs on its reader thread, the node takes them raw from "
        f"the peer, which publishes {args.offer:g}x faster than recsm-run steps, on the same cores (its CPU is in the "
        "last column). The peer subscribes to "
        + ("the disparity alone (its arrival times are the measure): the node builds and publishes the other three all "
           "the same (a publish costs the node the same with or without a subscriber), and what a consumer does with "
           "them is the consumer's work, not the node's. " if args.consume == "disparity" else
           "all four outputs, as RViz would: their decoding shares the cores. ")
        + "The node steps the newest pair (`dropped` counts the others), so its latency is the wait "
        "for the frame in flight, its own step and the publishing: about one and a half steps.",
    ]
    data = {"cpu": cpu_name(), "cores": os.cpu_count(), "bundle": portable(args.bundle), "video": portable(args.video),
            "frame_size": [h, w], "distinct_frames": distinct, "frames": length, "offer": args.offer,
            "fastdds_profile": args.fastdds_profile, "rounds": rounds, "ratio": ratio, "ratio_range": [min(ratios), max(ratios)],
            "best_ratio": best, "overhead": overhead}
    return "\n".join(lines) + "\n", data


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--recsm-run-child":
        recsm_run_child(*sys.argv[2:5], int(sys.argv[5]), sys.argv[6])
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bundle", type=Path)
    parser.add_argument("--video", type=Path, default=ROOT / "artifacts" / "sample" / "stereo.mkv")
    parser.add_argument("--frames", type=int, default=60, help="the sequence's length (the video forward and back)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--offer", type=float, default=1.5, help="the peer's rate over recsm-run's best (>= 1)")
    parser.add_argument("--provider", default="cpu")
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--fastdds-profile", default=str(FASTDDS_PROFILE.relative_to(ROOT)),
                        help="the Fast DDS profile of the node and the peer ('none': the middleware's defaults, which lose "
                             "most camera-sized images at sensor_data QoS)")
    parser.add_argument("--consume", choices=("disparity", "all"), default="disparity",
                        help="what the peer subscribes to: the disparity (its arrivals are the measure; the node builds "
                             "and publishes all four outputs either way) or all four, as RViz would (the consumer's "
                             "work then shares the cores)")
    parser.add_argument("--out", type=Path, default=ROOT / "artifacts" / "ros2-node.md")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.offer < 1:
        raise SystemExit("error: --offer must be >= 1: the peer offers frames at least as fast as inference")
    if args.frames < WARM_UP + TAIL + 4:
        raise SystemExit(f"error: --frames must be >= {WARM_UP + TAIL + 4}")
    if args.rounds < 1:
        raise SystemExit("error: --rounds must be >= 1")
    try:
        import rclpy  # noqa: F401
    except ImportError:
        raise SystemExit(f"error: {sys.executable} has no rclpy: run this with the ROS 2 venv's python (.venv-ros2/bin/python)")
    if args.fastdds_profile != "none" and not Path(args.fastdds_profile).is_file():
        raise SystemExit(f"error: --fastdds-profile {args.fastdds_profile}: no such file")
    if not (args.bundle / "manifest.json").is_file():
        raise SystemExit(f"error: {args.bundle} is no bundle (no manifest.json)")
    frames = [(record.left, record.right) for record in read_all(args.video)]
    size, distinct = frames[0][0].shape[:2], len(frames)
    order = forward_and_back(distinct, args.frames)
    rounds = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        write_frames(work, frames, order)
        del frames
        best_run = None
        for i in range(args.rounds):
            row = {"first": "recsm-run" if i % 2 == 0 else "node"}  # the first round: recsm-run's rate first
            for which in (("recsm-run", "node") if i % 2 == 0 else ("node", "recsm-run")):
                if which == "recsm-run":
                    row["recsm_run"] = recsm_run(args, work)
                    best_run = max(best_run or 0.0, row["recsm_run"]["fps"])
                else:
                    row["node"] = node_round(args, work, order, size, args.offer * best_run)
                print(f"round {i + 1}, {which}: {row['recsm_run' if which == 'recsm-run' else 'node']['fps']:.3f} frames/s",
                      flush=True)
            rounds.append(row)
    text, data = report(args, rounds, size, distinct, len(order))
    print("\n" + text)
    write_file_atomically(args.out, text.encode())
    if args.json:
        write_file_atomically(args.json, json_text(data, indent=1).encode())


if __name__ == "__main__":
    main()
