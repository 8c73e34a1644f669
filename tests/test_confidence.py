"""The per-pixel confidence, from the graph to every output: the runner's property, and --confidence /
--min-confidence marking the untrusted pixels invalid in each format's own convention."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from recsm.data.clip_writer import write_clip_folders, write_side_by_side_video
from recsm.data.synthetic import generate_clip
from recsm_export.cli.run import app
from recsm_export.files.disparity_io import read_kitti_png
from recsm_export.metrics.sparsification import calibration, sparsification
from recsm_export.runtime import StreamRunner
from recsm_export.runtime.depth import depth_from_disparity

SMALL_BUNDLE = Path(__file__).parent / "data" / "small-bundle"  # exported before confidence: schema 2
cli = CliRunner()


def run(*args):
    return cli.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def clip():
    return generate_clip(900_005, 64, 128, 4)


@pytest.fixture(scope="module")
def inputs(clip, tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    write_clip_folders(clip, root / "folders")
    write_side_by_side_video(clip, root / "sbs.mkv")
    (root / "rig.json").write_text('{"fx": 100, "baseline": 0.2}')
    return root


def test_a_schema_2_bundle_runs_and_has_no_confidence(clip):
    runner = StreamRunner.open(SMALL_BUNDLE, threads=1)
    assert runner.manifest.schema_version == 2 and not runner.has_confidence
    assert runner.confidence is None
    runner.step(clip.left[0], clip.right[0])
    assert runner.confidence is None


def test_the_confidence_is_the_graphs_placed_like_the_disparity(tiny_bundle, clip):
    runner = StreamRunner.open(tiny_bundle.bundle, threads=1)
    assert runner.manifest.schema_version == 3 and runner.has_confidence and runner.confidence is None
    small_left, small_right = clip.left[0][:48, :100], clip.right[0][:48, :100]  # padded into the 64x128 graph
    disparity = runner.step(small_left, small_right)
    confidence = runner.confidence
    assert confidence.shape == disparity.shape == (48, 100) and confidence.dtype == np.float32
    assert 0.0 <= confidence.min() <= confidence.max() <= 1.0
    # The keyframe graph's own output, cropped back: the same pixels the disparity came from.
    geometry, sessions = runner.geometry, runner.sessions
    placement = geometry.place(48, 100)
    outputs = sessions.run_keyframe(geometry.image_to_graph(small_left, placement), geometry.image_to_graph(small_right, placement))
    np.testing.assert_array_equal(confidence, outputs.confidence[0, 0, :48, :100])
    np.testing.assert_array_equal(disparity, outputs.shown[0, 0, :48, :100])
    confidence[:] = 0  # a copy: the runner's is unchanged
    assert runner.confidence.max() > 0
    # Frames larger than the graph are scaled down to fit, and the confidence scaled back, its values unscaled.
    big = runner.step(cv2.resize(clip.left[1], (256, 128)), cv2.resize(clip.right[1], (256, 128)))
    assert runner.confidence.shape == big.shape == (128, 256) and 0 <= runner.confidence.min() <= runner.confidence.max() <= 1


def test_sparsification_and_calibration_measure_what_they_say():
    rng = np.random.default_rng(0)
    gt = rng.uniform(10, 50, 20_000)
    wrong = rng.random(gt.size) < 0.2
    pred = np.where(wrong, gt + 10, gt + 0.5)
    perfect = sparsification(np.where(wrong, 0.1, 0.9), pred, gt)
    assert perfect.ause == pytest.approx(0, abs=1e-3) and perfect.d1_at(0.75) == 0
    assert perfect.area == pytest.approx(np.trapezoid(perfect.oracle, perfect.fractions))
    blind = sparsification(rng.random(gt.size), pred, gt)  # a confidence that knows nothing: D1 flat at 20 %
    assert blind.d1_at(0.5) == pytest.approx(0.2, abs=0.02) and blind.ause > 0.05
    assert blind.oracle_at(0.5) == 0 and blind.oracle_at(1.0) == pytest.approx(wrong.mean())
    calibrated = np.where(wrong, 0.2, 0.8)  # of the pixels said 0.8, 80 % are right only if they are
    outcome = rng.random(gt.size) < calibrated
    assert calibration(calibrated, outcome).ece < 0.02
    assert calibration(np.full(gt.size, 0.99), outcome).ece > 0.2


@pytest.mark.slow
def test_min_confidence_marks_the_same_pixels_invalid_in_every_output(tiny_bundle, inputs, tmp_path):
    video, gt = inputs / "sbs.mkv", inputs / "folders" / "disp"
    common = ("--video", video, "--threads", "1", "--npy", "--calib", inputs / "rig.json", "--depth", "--depth-npy", "--ply-every", "1")
    reference = tmp_path / "reference"
    result = run(tiny_bundle.bundle, *common, "--out", reference, "--confidence")
    assert result.exit_code == 0, result.output
    confidences = [np.load(reference / "confidence" / f"{i:06d}.npy") for i in range(4)]
    for i, c in enumerate(confidences):  # the PNG: value x 65535
        png = cv2.imread(str(reference / "confidence" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and np.array_equal(png, np.rint(c * 65535).astype(np.uint16))
    threshold = float(np.median(np.concatenate([c.ravel() for c in confidences])))  # half the pixels go
    out = tmp_path / "kept"
    result = run(tiny_bundle.bundle, *common, "--out", out, "--min-confidence", threshold, "--gt", gt)
    assert result.exit_code == 0, result.output
    assert not (out / "confidence").exists()  # --min-confidence alone writes no confidence files
    stats = json.loads((out / "stats.json").read_text())
    densities = stats["confidence"]["kept_density_per_frame"]
    for i, c in enumerate(confidences):
        dropped = c < threshold
        assert 0 < dropped.sum() < dropped.size and densities[i] == pytest.approx(1 - dropped.mean())
        whole = np.load(reference / "npy" / f"{i:06d}.npy")
        npy = np.load(out / "npy" / f"{i:06d}.npy")
        assert np.array_equal(np.isnan(npy), dropped) and np.array_equal(npy[~dropped], whole[~dropped])
        png_disparity, png_valid = read_kitti_png(out / "disp" / f"{i:06d}.png")
        reference_png = read_kitti_png(reference / "disp" / f"{i:06d}.png")[0]
        assert not png_valid[dropped].any() and np.array_equal(png_disparity[~dropped], reference_png[~dropped])
        depth_mm = cv2.imread(str(out / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        depth_m = np.load(out / "depth_npy" / f"{i:06d}.npy")
        expected_m = depth_from_disparity(whole, 100.0, 0.2)
        assert (depth_mm[dropped] == 0).all() and np.isnan(depth_m[dropped]).all()
        np.testing.assert_array_equal(depth_m[~dropped], expected_m[~dropped])
        assert np.array_equal(depth_mm[~dropped], np.rint(np.clip(expected_m[~dropped] * 1000, 0, 65535)).astype(np.uint16))
        header = (out / "ply" / f"{i:06d}.ply").read_bytes().split(b"end_header")[0].decode()
        points = int(next(line.split()[-1] for line in header.splitlines() if line.startswith("element vertex")))
        assert points == int(((expected_m > 0) & ~dropped).sum())
    assert stats["confidence"]["mean_kept_density"] == pytest.approx(np.mean(densities))
    mean = stats["metrics"]["mean"]
    assert {"d1_kept", "density_kept", "ause", "sparsification_area"} <= set(mean) and 0 < mean["density_kept"] < 1
    assert mean["sparsification_area"] >= mean["ause"] >= 0


def test_confidence_options_on_a_bundle_without_one_are_one_line_errors(inputs, tmp_path):
    for option in (["--confidence"], ["--min-confidence", "0.5"]):
        result = run(SMALL_BUNDLE, "--video", inputs / "sbs.mkv", "--out", tmp_path / "out", *option)
        assert result.exit_code == 1 and "need a bundle whose graphs output a confidence" in result.output, result.output
        assert len(result.output.strip().splitlines()) <= 2 and not (tmp_path / "out").exists()
    for bad in ("1.5", "-0.1", "nan"):
        result = run(SMALL_BUNDLE, "--video", inputs / "sbs.mkv", "--out", tmp_path / "out", "--min-confidence", bad)
        assert result.exit_code == 2, (bad, result.output)


@pytest.mark.slow
def test_resume_refuses_a_changed_min_confidence_and_carries_it_when_the_same(tiny_bundle, inputs, tmp_path):
    import os
    import signal

    from recsm_export.stream.job import RunOptions, run_stream
    from recsm_export.stream.source_spec import SourceSpec, open_source

    video = inputs / "sbs.mkv"
    reference, out = tmp_path / "reference", tmp_path / "out"
    assert run(tiny_bundle.bundle, "--video", video, "--out", reference, "--threads", "1", "--npy", "--min-confidence", "0.5").exit_code == 0

    def interrupt(frames, fps):
        if frames == 2:
            os.kill(os.getpid(), signal.SIGINT)

    runner = StreamRunner.open(tiny_bundle.bundle, threads=1)
    result = run_stream(runner, open_source(SourceSpec(video=str(video))), RunOptions(out=out, write_npy=True, min_confidence=0.5), progress=interrupt)
    assert result.interrupted == signal.SIGINT
    refused = run(tiny_bundle.bundle, "--video", video, "--out", out, "--threads", "1", "--npy", "--min-confidence", "0.25", "--resume")
    assert refused.exit_code == 1 and "min_confidence differ(s)" in refused.output, refused.output
    resumed = run(tiny_bundle.bundle, "--video", video, "--out", out, "--threads", "1", "--npy", "--min-confidence", "0.5", "--resume")
    assert resumed.exit_code == 0, resumed.output
    for i in range(4):
        np.testing.assert_array_equal(np.load(out / "npy" / f"{i:06d}.npy"), np.load(reference / "npy" / f"{i:06d}.npy"))
    assert (json.loads((out / "stats.json").read_text())["confidence"]["kept_density_per_frame"]
            == json.loads((reference / "stats.json").read_text())["confidence"]["kept_density_per_frame"])


def test_a_confidence_of_another_size_than_disp_is_refused_at_open_before_anything_is_written(inputs, tmp_path):
    """Issue 56.9: a bundle whose graphs declare (and output) a confidence at half the frame's size is one line at open,
    before the output folder exists, not a numpy broadcast error at the first frame."""
    from .confidence_bundle import confidence_bundle

    bundle = confidence_bundle(tmp_path / "bundle", pool=True)
    result = run(bundle, "--video", inputs / "sbs.mkv", "--out", tmp_path / "out", "--confidence")
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert result.exit_code == 1 and len(errors) == 1 and "Traceback" not in result.output, result.output
    assert "its outputs must all have the frame's size" in errors[0] and "confidence [1, 1, 32, 64]" in errors[0]
    assert not (tmp_path / "out").exists()
