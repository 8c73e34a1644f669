"""The live node's settings, written once: each field is one ROS parameter of recsm-ros2 (the same name), validated
where a NodeOptions is made, so the parameter callback rejects a bad value with the reason this file gives.

Fields marked `live` take effect on the next frame when set on a running node (`ros2 param set`); the others are
read when the node starts (a change is refused with that reason: restart the node).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from recsm_export.runtime.runner_options import FITS, RunnerOptions, option
from recsm_export.stream.output_options import threshold_problem

QOS_PROFILES = ("sensor_data", "reliable")
TRANSPORTS = ("raw", "compressed")


def setting(default, help: str, live: bool = False):
    """A node option: one ROS parameter, its help, and whether a running node takes a change."""
    return option(default, help, live=live)


@dataclass(frozen=True)
class NodeOptions:
    bundle: str = setting("", "the bundle directory written by recsm-export")
    providers: str = setting("", "comma-separated ONNX Runtime providers to choose from, e.g. openvino,cpu ('' : the bundle's "
                                 "fastest validated one usable here)")
    precision: str = setting("", "the bundle's precision variant, e.g. int8 ('' : its fastest usable one)")
    threads: int = setting(0, "ONNX Runtime intra-op threads (0: its default)")
    k: int = setting(0, "SCS count (0: the largest in the bundle)")
    fit: str = setting("pad", "frames smaller than the bundle: 'pad' or 'scale'")
    keyframe_every: int = setting(0, "re-seed through the keyframe graph every N frames (0: only when needed)", live=True)
    min_confidence: float = setting(0.0, "pixels whose confidence is below this are invalid (below min_disparity, no depth, "
                                         "no point); 0 keeps all", live=True)
    slop: float = setting(0.0, "seconds between the left and right stamps of a pair (0: exact stamps)", live=True)
    queue_size: int = setting(5, "messages kept per side while waiting for their partner")
    qos: str = setting("sensor_data", "the subscriptions' QoS profile: sensor_data (best effort, the cameras' usual) or reliable")
    image_transport: str = setting("raw", "raw (sensor_msgs/Image on left/image_rect) or compressed (CompressedImage on "
                                          "left/image_rect/compressed)")
    points: bool = setting(True, "publish points2 (needs the camera info)")
    max_stamp_gap: float = setting(1.0, "seconds between two stepped pairs' stamps beyond which the stream counts as a new one "
                                        "(state reset); 0: never", live=True)
    status_every: int = setting(100, "a status line every N frames stepped (0: none)", live=True)

    def __post_init__(self) -> None:
        for name in ("threads", "k", "keyframe_every", "status_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {self.queue_size}")
        if self.fit not in FITS:
            raise ValueError(f"fit must be one of {', '.join(FITS)}, got {self.fit!r}")
        if threshold_problem(self.min_confidence):
            raise ValueError(f"min_confidence {threshold_problem(self.min_confidence)}")
        for name in ("slop", "max_stamp_gap"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a number of seconds >= 0, got {value}")
        if self.qos not in QOS_PROFILES:
            raise ValueError(f"qos must be one of {', '.join(QOS_PROFILES)}, got {self.qos!r}")
        if self.image_transport not in TRANSPORTS:
            raise ValueError(f"image_transport must be one of {', '.join(TRANSPORTS)}, got {self.image_transport!r}")

    def provider_list(self) -> tuple[str, ...] | None:
        return tuple(p.strip() for p in self.providers.split(",") if p.strip()) or None

    def runner_options(self) -> RunnerOptions:
        return RunnerOptions(self.provider_list(), self.k or None, self.precision or None, self.keyframe_every or None,
                             self.threads, self.fit)

    def values(self) -> dict:
        return asdict(self)

    @staticmethod
    def live(name: str) -> bool:
        return next(f.metadata["live"] for f in fields(NodeOptions) if f.name == name)

    @staticmethod
    def help(name: str) -> str:
        return next(f.metadata["help"] for f in fields(NodeOptions) if f.name == name)
