"""Which optional extra a command needs, and the one line that says so when it is not installed.

The base install (numpy, onnxruntime, OpenCV, typer, rich) is what a robot runs: `recsm-run`,
`recsm-calibrate`, `recsm-clip`, `recsm-textures` and the runtime. The model-side commands import torch at
module level, so their entry points come here first and import the command only once its extra is there:
a missing extra is one line naming it, not an ImportError traceback.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

# The top-level modules each extra provides (pyproject.toml's optional-dependencies).
EXTRA_MODULES = {
    "export": ("torch", "onnx", "onnxsim", "safetensors"),
    "ros": ("rosbags",),
    "ray": ("ray",),
    "foxglove": ("foxglove",),  # foxglove-sdk: the live view (--foxglove)
    "ros2": ("rclpy", "sensor_msgs", "stereo_msgs"),  # recsm-ros2; a robot's sourced ROS 2 provides them as well
}

# command -> (module holding its main(), the extra it needs)
MODEL_COMMANDS = {
    "recsm-export": ("recsm_export.cli.export", "export"),
    "recsm-train": ("recsm.cli.train", "export"),
    "recsm-train-confidence": ("recsm.cli.train_confidence", "export"),
    "recsm-eval": ("recsm.cli.evaluate", "export"),
    "recsm-compare": ("recsm.cli.compare", "export"),
}


class MissingExtraError(RuntimeError):
    """An optional extra's module is not importable."""


def missing_modules(extra: str) -> list[str]:
    return [name for name in EXTRA_MODULES[extra] if importlib.util.find_spec(name) is None]


def require_extra(extra: str, purpose: str) -> None:
    """MissingExtraError naming the extra and its pip command unless every module it provides is importable."""
    missing = missing_modules(extra)
    if missing:
        raise MissingExtraError(f"{purpose} needs the '{extra}' extra ({', '.join(missing)} not installed): "
                                f"pip install 'recsm-deploy[{extra}]'")


def launch(command: str) -> None:
    module, extra = MODEL_COMMANDS[command]
    try:
        require_extra(extra, command)
    except MissingExtraError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(1)
    importlib.import_module(module).main()


def export() -> None:
    launch("recsm-export")


def train() -> None:
    launch("recsm-train")


def evaluate() -> None:
    launch("recsm-eval")


def compare() -> None:
    launch("recsm-compare")


def train_confidence() -> None:
    launch("recsm-train-confidence")
