"""Foxglove's own client library as a viewer (npm @foxglove/ws-protocol over ws, tests/foxglove_client/client.js):
what the tests of recsm-run --foxglove and recsm-ros2 --foxglove connect with, and why it cannot run here, if not."""

import shutil
import socket
import subprocess
from pathlib import Path

from .ros2_env import ROOT

CLIENT = ROOT / "tests" / "foxglove_client"


def why_no_viewer() -> str:
    """'' where the client can run, else why not."""
    if shutil.which("node") is None:
        return "node is not installed"
    if not (CLIENT / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        return f"the client's npm packages are not installed: npm install --prefix {CLIENT.relative_to(ROOT)}"
    return ""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def viewer(port: int, out: Path, seconds: float, *flags) -> subprocess.Popen:
    """The client connecting (retrying until the server is up) to ws://127.0.0.1:PORT, writing what it decoded per
    topic to OUT when the server closes or after SECONDS."""
    return subprocess.Popen(["node", str(CLIENT / "client.js"), f"ws://127.0.0.1:{port}", str(out), str(seconds), *flags])
