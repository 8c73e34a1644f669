"""The base install is what a robot gets: a wheel built with `pip wheel --no-deps .`, installed into a
fresh virtual environment with its base dependencies (and the `ray` and `ros` extras: --videos over videos and
a bag) and no torch. recsm-run, StreamRunner, recsm-calibrate and --videos must give the same files there, byte
for byte, as in the full install that runs this test; the model-side commands name the extra they need.

The committed bundle (tests/data/small-bundle, see tests/data/README.md) is read by both installs.
Installing takes a minute or two from PyPI."""

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import numpy as np
import pytest

from recsm.data.clip_writer import write_side_by_side_video
from recsm.data.synthetic import generate_clip
from recsm_export.camera.calibration_files import load_calibration

from .virtual_rig import SQUARE, write_board_folder

pytestmark = [pytest.mark.slow, pytest.mark.install]

ROOT = Path(__file__).resolve().parents[1]
BUNDLE = ROOT / "tests" / "data" / "small-bundle"
FULL_BIN = Path(sys.executable).parent

STEP_FRAMES = """
import sys
import numpy as np
from recsm_export.runtime import StreamRunner
frames = np.load(sys.argv[2])
runner = StreamRunner.open(sys.argv[1], threads=1)
np.save(sys.argv[3], np.stack([runner.step(left, right) for left, right in zip(frames["left"], frames["right"])]))
"""


class Install:
    """One installation's interpreter and commands, run outside the repository so that only what is
    installed is importable."""

    def __init__(self, bin_dir: Path, cwd: Path):
        self.bin_dir, self.cwd = bin_dir, cwd
        self.env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
        self.env["PATH"] = f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"

    def run(self, command: str, *args, check: bool = True) -> subprocess.CompletedProcess:
        result = subprocess.run([str(self.bin_dir / command), *map(str, args)], cwd=self.cwd, env=self.env,
                                capture_output=True, text=True, timeout=600)
        if check:
            assert result.returncode == 0, f"{command} {args}: {result.stderr[-2000:]}"
        return result


def _has_setuptools(major: int) -> bool:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return int(version("setuptools").split(".")[0]) >= major
    except (PackageNotFoundError, ValueError):
        return False


@pytest.fixture(scope="module")
def installs(tmp_path_factory):
    root = tmp_path_factory.mktemp("base-install")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    # The full install's setuptools builds it when it is recent enough: an isolated build fetches its own first.
    subprocess.run([*pip, "wheel", "--no-deps", *(["--no-build-isolation"] if _has_setuptools(68) else []), "-w",
                    root / "wheel", ROOT], check=True, capture_output=True)
    wheel = next((root / "wheel").glob("recsm_deploy-*.whl"))
    venv.create(root / "venv")  # no pip of its own: this pip installs into it (--python), a venv's ensurepip costs more
    base_bin = root / "venv" / "bin"
    subprocess.run([*pip, "--python", base_bin / "python", "install", "--no-compile", f"{wheel}[ray,ros]"],
                   check=True, capture_output=True)
    work = root / "work"
    work.mkdir()
    return Install(base_bin, work), Install(FULL_BIN, work)


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    from .test_ros_bags import BagBuilder

    root = tmp_path_factory.mktemp("base-clips")
    (root / "videos").mkdir()
    for index, name in enumerate(("a", "b")):
        write_side_by_side_video(generate_clip(31 + index, 64, 128, 5), root / "videos" / f"{name}.mkv")
    builder = BagBuilder(1)  # a raw bag with its rig's CameraInfo, as a robot records it
    builder.write(root / "videos" / "drive.bag", builder.stereo_messages(generate_clip(33, 64, 128, 4)))
    clip = generate_clip(31, 64, 128, 5)
    np.savez(root / "frames.npz", left=clip.left, right=clip.right)
    (root / "rig.json").write_text(json.dumps({"fx": 120.0, "baseline": 0.12}))
    return root


def output_files(folder: Path) -> dict[str, bytes]:
    """Every disparity and depth file under a result folder, by relative path (not stats.json: it has timings)."""
    return {str(path.relative_to(folder)): path.read_bytes() for path in sorted(folder.rglob("*"))
            if path.is_file() and path.parent.name in ("disp", "npy", "depth", "depth_npy")}


def test_the_base_install_has_no_torch_and_carries_its_package_data(installs):
    base, _ = installs
    assert base.run("python", "-c", "import torch", check=False).returncode != 0
    assert base.run("python", "-c", "import onnx", check=False).returncode != 0
    data = base.run("python", "-c", "import importlib.resources as r; "
                    "print(r.files('recsm.data').joinpath('evaluation_views.json').is_file())")
    assert data.stdout.strip() == "True"


def test_recsm_run_and_stream_runner_match_the_full_install_byte_for_byte(installs, clips, tmp_path):
    base, full = installs
    video, rig = clips / "videos" / "a.mkv", clips / "rig.json"
    for install, name in ((base, "base"), (full, "full")):
        install.run("recsm-run", BUNDLE, "--video", video, "--out", tmp_path / name, "--threads", "1", "--npy",
                    "--calib", rig, "--depth")
        install.run("python", "-c", STEP_FRAMES, BUNDLE, clips / "frames.npz", tmp_path / f"{name}.npy")
    base_files, full_files = output_files(tmp_path / "base"), output_files(tmp_path / "full")
    assert len(base_files) == 15 and base_files == full_files  # 5 frames: disp/, npy/, depth/
    stepped = np.load(tmp_path / "base.npy")
    assert stepped.shape == (5, 64, 128) and np.isfinite(stepped).all() and stepped.std() > 0
    assert (tmp_path / "base.npy").read_bytes() == (tmp_path / "full.npy").read_bytes()


def test_recsm_calibrate_in_the_base_install_matches_the_full_install(installs, tmp_path):
    base, full = installs
    boards = write_board_folder(tmp_path / "boards")
    for install, name in ((base, "base"), (full, "full")):
        install.run("recsm-calibrate", boards, "--board", "9x6", "--square", SQUARE, "--out", tmp_path / f"{name}.yaml")
    ours, theirs = load_calibration(tmp_path / "base.yaml"), load_calibration(tmp_path / "full.yaml")
    for name in ("k1", "d1", "k2", "d2", "r", "t"):
        np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name), err_msg=name)


@pytest.mark.ray
def test_many_streams_in_the_base_install_match_single_stream_runs(installs, clips, tmp_path):
    """Videos and a bag as sources (the bag rectified by its CameraInfo), against the full install's single runs."""
    base, full = installs
    base.run("recsm-run", BUNDLE, "--videos", clips / "videos", "--out", tmp_path / "job", "--workers", "1",
             "--threads", "1")
    for name, source in (("a", "a.mkv"), ("b", "b.mkv"), ("drive", "drive.bag")):
        flag = "--bag" if source.endswith(".bag") else "--video"
        full.run("recsm-run", BUNDLE, flag, clips / "videos" / source, "--out", tmp_path / name, "--threads", "1")
        assert output_files(tmp_path / "job" / name) == output_files(tmp_path / name) != {}


@pytest.mark.parametrize("command", ["recsm-export", "recsm-train", "recsm-eval", "recsm-compare"])
def test_model_commands_in_the_base_install_name_the_extra_to_install(installs, command):
    base, _ = installs
    result = base.run(command, "--help", check=False)
    assert result.returncode == 1 and result.stdout == ""
    assert result.stderr.strip().splitlines() == [
        f"error: {command} needs the 'export' extra (torch, onnx, onnxsim, safetensors not installed): "
        "pip install 'recsm-deploy[export]'"]
