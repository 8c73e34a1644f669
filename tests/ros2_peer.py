"""A ROS 2 camera and recorder written apart from the toolkit (rclpy, the message packages, numpy and OpenCV only):
what recsm-ros2 sees on a robot, and what a consumer of its topics receives.

    python ros2_peer.py PLAN.json OUT.npz

PLAN.json: {"frames": "frames.npz" (left_N / right_N arrays, RGB uint8), "plan": [{"left": "left_0", "right":
"right_0" or null, "info": true, "shift_ns": 0}, ...], "rig": {"fx", "cx", "cy", "baseline"}, "transport": "raw" or
"compressed", "encoding": "rgb8" / "bgr8" / "mono8", "qos": "sensor_data" or "reliable", "rate": fps, "lockstep": wait for
each frame's disparity before the next, "settle_s": how long to record after the last frame, "namespace": "", "keep":
false to record only when each output arrived (not its pixels: a benchmark's consumer), "subscribe": the outputs to
subscribe to (all four; the disparity always), "node": the node's name}

A frame of the plan may also carry "set_parameters": {name: value} (set on the node through its set_parameters
service before the frame is sent, the answers awaited), "describe_parameters": [name, ...] (their descriptors, after)
and "get_parameters": [name, ...] (their values, last):
each answer goes to the report's "parameters", with the frame it came before.

Each frame is stamped as a camera stamps it, with the time it is sent (plus its shift_ns: a stream that jumps). It
publishes left/image_rect and right/image_rect (or their /compressed) with left/camera_info and right/camera_info,
and records every disparity (stereo_msgs/DisparityImage), confidence, depth (32FC1 Image) and points2
(PointCloud2) the node publishes, by stamp, into OUT.npz. It waits until the node's subscriptions and publishers are
matched before the first frame, so discovery loses nothing.
"""

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import rclpy
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from stereo_msgs.msg import DisparityImage

POINT_ROWS = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])


def stamp_of(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def float_image(message: Image) -> np.ndarray:
    assert message.encoding == "32FC1" and not message.is_bigendian, message.encoding
    rows = np.frombuffer(bytes(message.data), np.uint8).reshape(message.height, message.step)
    return rows[:, : message.width * 4].copy().view("<f4")


class Peer:
    def __init__(self, plan: dict):
        self.plan = plan
        with np.load(Path(plan["frames"])) as frames:
            self.frames = {key: frames[key] for key in frames.files}  # read once: sending is the peer's only work
        self.keep = plan.get("keep", True)
        self.node = rclpy.create_node("camera_peer", namespace=plan.get("namespace", ""))
        qos = qos_profile_sensor_data if plan["qos"] == "sensor_data" else QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        compressed = plan["transport"] == "compressed"
        kind = CompressedImage if compressed else Image
        suffix = "/compressed" if compressed else ""
        self.images = [self.node.create_publisher(kind, f"{side}/image_rect{suffix}", qos) for side in ("left", "right")]
        self.infos = [self.node.create_publisher(CameraInfo, f"{side}/camera_info", qos) for side in ("left", "right")]
        self.received = {"disparity": {}, "confidence": {}, "depth": {}, "points2": {}}
        self.meta = {}
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        outputs = {"disparity": (DisparityImage, self.on_disparity),
                   "confidence": (Image, lambda m: self.on_image("confidence", m)),
                   "depth": (Image, lambda m: self.on_image("depth", m)), "points2": (PointCloud2, self.on_points)}
        wanted = plan.get("subscribe", list(outputs))
        self.subscriptions = [self.node.create_subscription(outputs[name][0], name, outputs[name][1], reliable)
                              for name in ["disparity"] + [name for name in wanted if name != "disparity"]]
        node = plan.get("node", "recsm_stereo")
        self.set_client = self.node.create_client(SetParameters, f"{node}/set_parameters")
        self.get_client = self.node.create_client(GetParameters, f"{node}/get_parameters")
        self.describe_client = self.node.create_client(DescribeParameters, f"{node}/describe_parameters")
        self.parameters = []
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def on_disparity(self, message: DisparityImage) -> None:
        stamp, now = stamp_of(message.header), time.time_ns()
        self.received["disparity"][stamp] = float_image(message.image) if self.keep else None
        self.meta[stamp] = {"f": message.f, "t": message.t, "min_disparity": message.min_disparity,
                            "frame_id": message.header.frame_id, "received_ns": now}

    def on_image(self, name: str, message: Image) -> None:
        self.received[name][stamp_of(message.header)] = float_image(message) if self.keep else None

    def on_points(self, message: PointCloud2) -> None:
        names = [f.name for f in message.fields]
        assert names == ["x", "y", "z", "rgb"] and message.point_step == 16, (names, message.point_step)
        rows = np.frombuffer(bytes(message.data), POINT_ROWS).copy() if self.keep else None
        self.received["points2"][stamp_of(message.header)] = rows

    def call(self, client, request, timeout: float = 10.0):
        if not client.wait_for_service(timeout_sec=timeout):
            raise SystemExit(f"the node's {client.srv_name} service never appeared within {timeout:g} s")
        future = client.call_async(request)
        if not self.spin_for(timeout, future.done):
            raise SystemExit(f"{client.srv_name} did not answer within {timeout:g} s")
        return future.result()

    def set_parameters(self, frame: int, values: dict) -> None:
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()
                                                    for name, value in values.items()])
        results = self.call(self.set_client, request).results
        for (name, value), result in zip(values.items(), results):
            self.parameters.append({"frame": frame, "set": name, "value": value, "successful": result.successful,
                                    "reason": result.reason})

    def describe_parameters(self, frame: int, names: list) -> None:
        for d in self.call(self.describe_client, DescribeParameters.Request(names=names)).descriptors:
            self.parameters.append({"frame": frame, "describe": d.name, "type": Parameter.Type(d.type).name,
                                    "description": d.description, "constraints": d.additional_constraints,
                                    "dynamic_typing": d.dynamic_typing})

    def get_parameters(self, frame: int, names: list) -> None:
        values = self.call(self.get_client, GetParameters.Request(names=names)).values
        for name, value in zip(names, values):
            self.parameters.append({"frame": frame, "get": name, "value": parameter_value_to_python(value)})

    def spin_for(self, seconds: float, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
            if until is not None and until():
                return True
        return until is None

    def wait_for_node(self, timeout: float = 30.0) -> None:
        def matched():
            return (all(p.get_subscription_count() > 0 for p in self.images + self.infos)
                    and self.subscriptions[0].get_publisher_count() > 0)
        if not self.spin_for(timeout, matched):
            raise SystemExit("the node's topics never matched within 30 s")
        self.spin_for(0.5)  # both sides' discovery settles

    def header(self, message, stamp: int, frame_id: str):
        message.header.stamp.sec, message.header.stamp.nanosec = stamp // 1_000_000_000, stamp % 1_000_000_000
        message.header.frame_id = frame_id
        return message

    def image(self, rgb: np.ndarray, stamp: int, frame_id: str):
        if self.plan["transport"] == "compressed":
            message = CompressedImage(format="png")
            message.data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
            return self.header(message, stamp, frame_id)
        encoding = self.plan["encoding"]
        pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., :1]}[encoding]
        pixels = np.ascontiguousarray(pixels)
        message = Image(height=pixels.shape[0], width=pixels.shape[1], encoding=encoding, is_bigendian=0,
                        step=pixels.shape[1] * pixels.shape[2])
        message.data = pixels.tobytes()
        return self.header(message, stamp, frame_id)

    def camera_info(self, side: int, height: int, width: int, stamp: int):
        rig = self.plan["rig"]
        fx, cx, cy = rig["fx"] * width / rig["width"], rig["cx"] * width / rig["width"], rig["cy"] * height / rig["height"]
        p = [fx, 0.0, cx, -fx * rig["baseline"] if side else 0.0, 0.0, fx, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        message = CameraInfo(height=height, width=width, distortion_model="plumb_bob", d=[0.0] * 5,
                             k=[fx, 0.0, cx, 0.0, fx, cy, 0.0, 0.0, 1.0], r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], p=p)
        return self.header(message, stamp, "left_camera" if side == 0 else "right_camera")

    def run(self) -> dict:
        self.wait_for_node()
        period = 1.0 / self.plan["rate"] if self.plan["rate"] else 0.0
        sent = []
        started = time.monotonic()
        for i, frame in enumerate(self.plan["plan"]):
            if frame.get("set_parameters"):
                self.set_parameters(i, frame["set_parameters"])
            if frame.get("describe_parameters"):
                self.describe_parameters(i, frame["describe_parameters"])
            if frame.get("get_parameters"):
                self.get_parameters(i, frame["get_parameters"])
            due = started + i * period
            self.spin_for(max(0.0, due - time.monotonic()))
            stamp = time.time_ns() + frame.get("shift_ns", 0)
            left = self.frames[frame["left"]]
            height, width = left.shape[:2]
            for side, key in enumerate((frame["left"], frame["right"])):
                if key is None:
                    continue
                if frame["info"]:
                    self.infos[side].publish(self.camera_info(side, height, width, stamp))
                self.images[side].publish(self.image(self.frames[key], stamp, "left_camera" if side == 0 else "right_camera"))
            sent.append({"stamp_ns": stamp, "sent_ns": time.time_ns()})
            if self.plan["lockstep"] and frame["right"] is not None:
                self.spin_for(20.0, lambda: stamp in self.received["disparity"])
        self.spin_for(self.plan.get("settle_s", 1.0))
        return {"sent": sent, "seconds": time.monotonic() - started, "parameters": self.parameters}


def main() -> None:
    plan = json.loads(Path(sys.argv[1]).read_text())
    rclpy.init()
    peer = Peer(plan)
    try:
        report = peer.run()
    finally:
        arrays = {f"{name}_{stamp}": values for name, by_stamp in peer.received.items() for stamp, values in by_stamp.items()
                  if values is not None}
        np.savez(sys.argv[2], **arrays)
        Path(sys.argv[2]).with_suffix(".json").write_text(json.dumps({**(locals().get("report") or {}), "meta": peer.meta}))
        peer.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
