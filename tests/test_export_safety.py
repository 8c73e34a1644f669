"""An export never deletes what it did not make, and recovers from one that was killed."""

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from recsm_export.export import bundle as bundle_io
from recsm_export.export.pipeline import export_bundle
from recsm_export.runtime.runner import load_manifest

from .conftest import tiny_options


def test_an_export_onto_a_directory_that_is_not_a_bundle_is_refused_and_leaves_it_intact(tmp_path):
    target = tmp_path / "thesis"
    target.mkdir()
    (target / "thesis.tex").write_text("years of work\n")
    with pytest.raises(FileExistsError, match="thesis exists and is not a RecSM bundle"):
        export_bundle(tiny_options(target, k=[1]), log=lambda m: None)
    assert (target / "thesis.tex").read_text() == "years of work\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]


def test_an_export_onto_a_file_is_refused(tmp_path):
    target = tmp_path / "notes.txt"
    target.write_text("mine\n")
    with pytest.raises(FileExistsError, match="is not a directory"):
        export_bundle(tiny_options(target, k=[1]), log=lambda m: None)
    assert target.read_text() == "mine\n"


@pytest.mark.slow
def test_an_export_replaces_its_own_earlier_bundle(tiny_bundle, tmp_path):
    out = tmp_path / "bundle"
    shutil.copytree(tiny_bundle.bundle, out)
    export_bundle(tiny_options(out, k=[1]), log=lambda m: None)
    assert sorted(load_manifest(out).graphs) == ["init", "recsm_k1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_commit_killed_between_its_renames_is_undone_by_the_next_export(tiny_bundle, tmp_path):
    out = tmp_path / "bundle"
    pid = _dead_pid()
    shutil.copytree(tiny_bundle.bundle, tmp_path / f".bundle.old-{pid}")  # the old bundle, moved aside
    (tmp_path / f".bundle.partial-{pid}-x1y2").mkdir()  # the staging directory of the killed export
    messages = []
    bundle_io.recover_leftovers(out, messages.append)
    load_manifest(out)  # the old bundle is back, whole
    assert (out / "manifest.json").read_bytes() == (tiny_bundle.bundle / "manifest.json").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]
    assert any("restored" in m for m in messages) and any("removed" in m for m in messages)


def test_an_export_killed_mid_run_leaves_the_old_bundle_and_the_next_one_cleans_up(tiny_bundle, tmp_path):
    out = tmp_path / "bundle"
    shutil.copytree(tiny_bundle.bundle, out)
    code = ("from recsm_export.export.pipeline import export_bundle; from tests.conftest import tiny_options; "
            f"export_bundle(tiny_options({str(out)!r}, k=[1, 2, 3], frames=3))")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    child = subprocess.Popen([sys.executable, "-c", code], cwd=root)
    deadline = time.time() + 240
    while not any(p.name.startswith(".bundle.partial-") for p in tmp_path.iterdir()):
        assert child.poll() is None and time.time() < deadline, "the export ended before it staged anything"
        time.sleep(0.05)
    time.sleep(1.0)  # somewhere inside the export
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert load_manifest(out).graphs  # the old bundle still opens
    messages = []
    export_bundle(tiny_options(out, k=[1]), log=messages.append)
    assert any(m.startswith("removed .bundle.partial-") for m in messages)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]


@pytest.mark.parametrize("opset", [99, 9])
def test_an_opset_the_exporter_cannot_write_is_a_clear_error_before_any_work(tmp_path, opset):
    with pytest.raises(ValueError, match=f"--opset {opset}: the exporter writes opsets 13..20"):
        export_bundle(tiny_options(tmp_path / "b", k=[1], opset=opset), log=lambda m: None)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("option, value", [("--precision", "int4"), ("--height", "0"), ("--frames", "0"), ("--atol", "-1"),
                                           ("--gate-frames", "1"), ("--threads", "-3"),
                                           # issue 48.12: these exited 1, or (an empty precision list) wrote a bundle
                                           ("--opset", "99"), ("--opset", "0"), ("--preset", "huge"), ("--precision", "")])
def test_a_bad_option_value_is_a_usage_error_before_any_work(tmp_path, option, value):
    """Issue 36.17: exit 2 for a bad value (the README's promise), nothing written."""
    from typer.testing import CliRunner

    from recsm_export.cli.export import app

    result = CliRunner().invoke(app, ["--random-init", "--preset", "tiny", "--out", str(tmp_path / "b"), option, value])
    assert result.exit_code == 2 and option in result.output, result.output
    assert not any(tmp_path.iterdir())
