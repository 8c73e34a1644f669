"""Where the tests find a Python with ROS 2 (rclpy and the message packages) and with foxglove-sdk.

The ROS 2 wheels from PyPI add a .pth file that re-executes every Python process of their environment, so the test
command keeps them in a virtual environment of their own, `.venv-ros2` beside the project (the README's test
command makes it). A robot's sourced ROS 2 works too: RECSM_ROS2_PYTHON names its python, or the test's own python
has rclpy. The processes run this checkout's code (PYTHONPATH), whatever that environment has installed.
"""

import functools
import itertools
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ROS_MODULES = "import rclpy, sensor_msgs.msg, stereo_msgs.msg, numpy, cv2, onnxruntime"
_domains = itertools.count()


def environment(**extra) -> dict:
    env = {key: value for key, value in os.environ.items() if not key.startswith("PYTEST")}
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra)
    return env


def _candidates() -> list[str]:
    given = os.environ.get("RECSM_ROS2_PYTHON")
    found = [given] if given else []
    found += [str(ROOT / ".venv-ros2" / "bin" / "python"), sys.executable]
    return [c for c in found if c and Path(c).exists()]


@functools.lru_cache(maxsize=None)
def python_with(modules: str) -> tuple[str | None, str]:
    """(a python that imports `modules`, '') or (None, why none does)."""
    tried = []
    for candidate in _candidates():
        result = subprocess.run([candidate, "-c", modules], env=environment(), capture_output=True, text=True, timeout=60)
        if result.returncode == 0:
            return candidate, ""
        tried.append(f"{candidate}: {(result.stderr.strip().splitlines() or ['?'])[-1]}")
    return None, (f"no python here runs {modules!r} (" + "; ".join(tried) + "); make one: python3 -m venv .venv-ros2 && "
                  ".venv-ros2/bin/pip install -e '.[ros2,foxglove]' (the README's test command does)")


def ros_python() -> tuple[str | None, str]:
    return python_with(ROS_MODULES)


def foxglove_python() -> tuple[str | None, str]:
    return python_with("import foxglove.channels, numpy, cv2, onnxruntime")


def ros_environment() -> dict:
    """A test's own ROS graph: loopback discovery only, a domain of its own (one per call)."""
    domain = 1 + (os.getpid() * 7 + next(_domains)) % 100
    return environment(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", RCUTILS_COLORIZED_OUTPUT="0",
                       PYTHONUNBUFFERED="1")
