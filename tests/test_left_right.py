"""The opt-in left-right mode: a second, mirrored pass through the same graphs with its own state, whose right-view
disparity checks the left one (recsm_export/runtime/left_right.py)."""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from recsm import RecSM, RecSMConfig
from recsm.data.clip_writer import write_clip_folders
from recsm.data.synthetic import generate_clip
from recsm.model.analytic_confidence import AnalyticConfidenceConfig
from recsm.model.checkpoint import save_checkpoint
from recsm_export.cli.run import app
from recsm_export.export.pipeline import export_bundle
from recsm_export.runtime import StreamRunner
from recsm_export.runtime.left_right import OUTSIDE, left_right_confidence, left_right_difference

from .conftest import tiny_options

WEIGHTS = (0.9, -0.7, 0.3)


def test_the_difference_reads_the_right_views_disparity_at_each_match():
    left = np.full((2, 10), 3.0, np.float32)
    right = np.full((2, 10), 3.0, np.float32)
    right[:, 5] = 4.0  # read by the left pixel 8 (8 - 3 = 5), and half of it by nobody else
    difference = left_right_difference(left, right)
    assert (difference[:, :3] == OUTSIDE).all()  # matches left of the right view's first column
    assert difference[0, 8] == pytest.approx(1.0) and difference[0, 7] == 0.0
    left[0, 6] = 3.5  # its match at 2.5: halfway between columns 2 and 3 of the right view
    right[0, 2], right[0, 3] = 1.0, 2.0
    assert left_right_difference(left, right)[0, 6] == pytest.approx(3.5 - 1.5)


@pytest.fixture(scope="module")
def left_right_bundle(tmp_path_factory):
    root = tmp_path_factory.mktemp("left-right")
    torch.manual_seed(0)
    analytic = AnalyticConfidenceConfig(photometric_scale=10.0, gradient_scale=1.0, logit_scale=-1.0, logit_offset=1.0, left_right=WEIGHTS)
    checkpoint = save_checkpoint(RecSM(RecSMConfig.preset("tiny", confidence_map="analytic", analytic=analytic)).eval(),
                                 root / "tiny.safetensors", {})
    report = export_bundle(tiny_options(root / "bundle", random_init=False, checkpoint=checkpoint, k=[2]), log=lambda m: None)
    return report.bundle


@pytest.fixture(scope="module")
def clip():
    return generate_clip(900_006, 64, 128, 4)


@pytest.mark.slow
def test_the_confidence_is_the_single_pass_one_checked_by_the_mirrored_stream(left_right_bundle, clip):
    both = StreamRunner.open(left_right_bundle, threads=1, left_right=True)
    single = StreamRunner.open(left_right_bundle, threads=1)
    mirrored = StreamRunner.open(left_right_bundle, threads=1)
    assert both.left_right and not single.left_right
    for left, right in zip(clip.left, clip.right):
        disparity = both.step(left, right)
        np.testing.assert_array_equal(disparity, single.step(left, right))  # the disparity is the single pass's
        right_disparity = mirrored.step(right[:, ::-1].copy(), left[:, ::-1].copy())[:, ::-1]
        expected = left_right_confidence(single.confidence, left_right_difference(disparity, right_disparity), WEIGHTS)
        np.testing.assert_allclose(both.confidence, expected, atol=1e-6)
    assert both.stats.frames == len(clip)


@pytest.mark.slow
def test_a_left_right_snapshot_continues_both_streams_exactly(left_right_bundle, clip):
    whole = StreamRunner.open(left_right_bundle, threads=1, left_right=True)
    for left, right in zip(clip.left, clip.right):
        whole.step(left, right)
    first = StreamRunner.open(left_right_bundle, threads=1, left_right=True)
    first.step(clip.left[0], clip.right[0])
    first.step(clip.left[1], clip.right[1])
    resumed = StreamRunner.open(left_right_bundle, threads=1, left_right=True)
    resumed.restore(first.snapshot())
    for left, right in zip(clip.left[2:], clip.right[2:]):
        resumed.step(left, right)
    np.testing.assert_array_equal(resumed.confidence, whole.confidence)
    with pytest.raises(ValueError, match="left_right"):
        StreamRunner.open(left_right_bundle, threads=1).restore(first.snapshot())


def test_a_bundle_without_left_right_weights_is_refused_in_one_line(tiny_bundle):
    with pytest.raises(ValueError, match="no left-right weights") as error:
        StreamRunner.open(tiny_bundle.bundle, threads=1, left_right=True)
    assert "\n" not in str(error.value)


@pytest.mark.slow
def test_recsm_run_left_right_writes_the_left_right_confidence(left_right_bundle, clip, tmp_path):
    write_clip_folders(clip, tmp_path / "folders")
    result = CliRunner().invoke(app, [str(left_right_bundle), "--video", str(tmp_path / "folders"), "--out", str(tmp_path / "out"),
                                      "--confidence", "--npy", "--left-right", "--threads", "1"])
    assert result.exit_code == 0, result.output
    runner = StreamRunner.open(left_right_bundle, threads=1, left_right=True)
    for left, right in zip(clip.left, clip.right):
        runner.step(left, right)
    written = sorted((tmp_path / "out" / "confidence").glob("*.npy"))
    np.testing.assert_allclose(np.load(written[-1]), runner.confidence, atol=1e-6)
    assert json.loads((tmp_path / "out" / "stats.json").read_text())  # the run finished whole
