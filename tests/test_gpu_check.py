"""benchmarks/gpu_check.sh on a machine without a GPU provider: one line per provider saying why, exit 0."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from recsm_export.runtime import providers

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(providers.status("cuda").available or providers.status("tensorrt").available,
                    reason="a GPU provider is here: the script would export and time for minutes (run it by hand)")
def test_without_a_gpu_the_script_says_why_per_provider_and_exits_0(tmp_path):
    # The script calls `python`: this interpreter's, as in the activated environment the README's commands use.
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    result = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), str(tmp_path / "gpu")], capture_output=True,
                            text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[0].startswith("CUDA: absent: ") and lines[1].startswith("Tensorrt: absent: ")
    assert lines[-1] == "no GPU provider here: nothing to measure" and len(lines) == 3
    assert not (tmp_path / "gpu").exists()
