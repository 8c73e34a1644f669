import dataclasses
import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from recsm import RecSM, RecSMConfig
from recsm.data.synthetic import generate_clip
from recsm.model.checkpoint import save_checkpoint
from recsm_export.export.pipeline import export_bundle, load_model
from recsm_export.runtime.runner import BundleChecksumError, StreamRunner

from .conftest import tiny_options


@pytest.fixture(scope="module")
def clip():
    return generate_clip(900_002, 64, 128, 5)


def run_in_subprocess(code: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_runtime_runs_with_torch_unimportable(tiny_bundle):
    result = run_in_subprocess(f"""
        import sys
        sys.modules["torch"] = None  # any 'import torch' now fails
        import numpy as np
        from recsm_export.runtime.runner import StreamRunner
        runner = StreamRunner.open({str(tiny_bundle.bundle)!r})
        frame = np.full((64, 128, 3), 100, np.uint8)
        print(runner.step(frame, frame).shape, "torch" in [m for m in sys.modules if sys.modules[m] is not None])
    """)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "(64, 128) False"


@pytest.mark.slow
def test_bundle_runner_py_works_from_a_copy_without_the_project(tiny_bundle, tmp_path):
    copy = tmp_path / "deployed"
    shutil.copytree(tiny_bundle.bundle, copy)
    result = run_in_subprocess("""
        import sys
        for name in ("torch", "recsm", "recsm_export"):
            sys.modules[name] = None  # neither the toolkit nor torch may be used
        sys.path.insert(0, ".")
        import numpy as np
        from runner import StreamRunner
        runner = StreamRunner.open(".")
        frame = np.random.default_rng(0).integers(0, 255, (64, 128, 3), dtype=np.uint8)
        runner.step(frame, frame)
        runner.step(frame, frame)
        print(runner.stats.frames, runner.stats.keyframes)
    """, cwd=copy)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "2 1"


@pytest.mark.slow
def test_state_carries_over_and_matches_torch_closed_loop(tiny_bundle, clip, tmp_path):
    model, _ = load_model(tiny_options(tmp_path))  # the same random-init weights as the bundle
    runner = StreamRunner.open(tiny_bundle.bundle, k=2)
    to_t = lambda a: torch.from_numpy(a).permute(2, 0, 1)[None].float()
    previous = None
    for left, right in zip(clip.left, clip.right):
        got = runner.step(left, right)
        with torch.no_grad():
            previous = model.keyframe(to_t(left), to_t(right)) if previous is None else model(to_t(left), to_t(right), previous, k=2)
        np.testing.assert_allclose(got, previous[0, 0].numpy(), atol=1e-3)
    assert runner.stats.keyframes == 1 and runner.stats.frames == 5
    # The second step depends on the first: another history gives another answer for the same frame.
    other = StreamRunner.open(tiny_bundle.bundle, k=2)
    other.reset(initial_disparity=np.full((64, 128), 30.0, np.float32))
    other.step(clip.left[0], clip.right[0])
    assert np.abs(other.step(clip.left[1], clip.right[1]) - two_steps_from_keyframe(tiny_bundle.bundle, clip)).max() > 0.5


@pytest.mark.slow
def test_a_bundle_that_shows_more_than_its_state_feeds_the_state_back(clip, tmp_path):
    """With the photometric term the graphs output what to show and, apart, the state: the runner shows the
    first and steps from the second, as torch's step() does."""
    torch.manual_seed(0)
    model = RecSM(dataclasses.replace(RecSMConfig.preset("tiny"), upsample_photometric=32.0)).eval()
    save_checkpoint(model, tmp_path / "shown.safetensors")
    report = export_bundle(tiny_options(tmp_path / "bundle", k=[2], random_init=False, checkpoint=tmp_path / "shown.safetensors"),
                           log=lambda m: None)
    for graph in report.manifest.graphs.values():
        assert [p.name for p in graph.outputs] == ["disp", "state", "confidence"]
    # Validation held each output to its own bounds, open loop: the state as well as what is shown.
    for validation in report.validations:
        assert len(validation.open_loop_state) == len(validation.open_loop) > 0
    assert "feed it, not `disp`, back" in (report.bundle / "README.md").read_text()
    runner = StreamRunner.open(report.bundle, consistency_ratio=1e9)  # an untrained model: no re-seeding by the policy
    runner.reset(initial_disparity=clip.disparity[0])
    to_t = lambda a: torch.from_numpy(a).permute(2, 0, 1)[None].float()
    state = torch.from_numpy(clip.disparity[0])[None, None]
    for left, right in zip(clip.left, clip.right):
        got = runner.step(left, right)
        with torch.no_grad():
            result = model.step(to_t(left), to_t(right), state, k=2)
        np.testing.assert_allclose(got, result.shown[0, 0].numpy(), atol=1e-3)
        assert (result.shown - result.state).abs().max() > 0.05  # shown and state differ: the runner fed back the right one
        state = result.state
    assert runner.stats.keyframes == 0 and runner.stats.frames == len(clip)
    # The keyframe graph too: its state, not its disp, is what the first step starts from.
    assert report.manifest.schema_version == 3 and model.confidence_head is not None  # runners that read only schema 1 refuse it
    runner = StreamRunner.open(report.bundle, consistency_ratio=1e9)
    state = None
    for left, right in zip(clip.left[:3], clip.right[:3]):
        got = runner.step(left, right)
        with torch.no_grad():
            result = model.step(to_t(left), to_t(right), state, k=None if state is None else 2)  # the keyframe runs every SCS
        np.testing.assert_allclose(got, result.shown[0, 0].numpy(), atol=1e-3)
        state = result.state
    assert runner.stats.keyframes == 1


def two_steps_from_keyframe(bundle, clip):
    runner = StreamRunner.open(bundle, k=2)
    runner.step(clip.left[0], clip.right[0])
    return runner.step(clip.left[1], clip.right[1])


def test_reseed_triggers(tiny_bundle, clip):
    runner = StreamRunner.open(tiny_bundle.bundle, keyframe_every=3)
    for i in range(4):
        runner.step(clip.left[i], clip.right[i])
    assert runner.stats.keyframe_reasons == {"first frame": 1, "every 3 frames": 1}
    runner.reset()
    runner.step(clip.left[0], clip.right[0])
    small = clip.left[0][:48, :96]
    runner.step(small, clip.right[0][:48, :96])
    assert runner.stats.keyframe_reasons["reset"] == 1
    assert runner.stats.keyframe_reasons["frame size changed"] == 1
    assert [r for _, r in runner.stats.keyframe_frames] == ["first frame", "every 3 frames", "reset", "frame size changed"]


def test_non_finite_output_reseeds(tiny_bundle, clip):
    runner = StreamRunner.open(tiny_bundle.bundle)
    runner.step(clip.left[0], clip.right[0])
    real = runner.sessions.step

    class NaNSession:
        def run(self, outputs, feeds):
            return [np.full_like(real.run(outputs, feeds)[0], np.nan)]

    runner.sessions.step = NaNSession()
    out = runner.step(clip.left[1], clip.right[1])
    assert np.all(np.isfinite(out))
    assert runner.stats.keyframe_reasons["non-finite output"] == 1


def test_scene_cut_is_detected_as_lost_track(tiny_bundle):
    """The threshold (2x the running photometric error, at least 6 levels) on a real cut."""
    scene_a = generate_clip(31, 64, 128, 4)
    scene_b = generate_clip(32, 64, 128, 2)
    runner = StreamRunner.open(tiny_bundle.bundle)
    runner.reset(initial_disparity=scene_a.disparity[0])  # a good seed: the untrained step graph keeps it
    for i in range(4):
        runner.step(scene_a.left[i], scene_a.right[i])
    assert runner.stats.keyframes == 0, runner.stats.keyframe_reasons
    before = runner.stats.last_photometric_error
    runner.step(scene_b.left[0], scene_b.right[0])
    assert runner.stats.keyframe_reasons["lost track"] == 1
    assert runner.stats.keyframe_frames[-1] == (4, "lost track")
    assert before < 6.0


def test_a_fall_of_the_mean_confidence_is_lost_track_and_survives_a_snapshot(tiny_bundle):
    """Issue 47.8 (docs/experiments.md, lost-track-signal): at a scene cut on dev clips the step's photometric error
    hardly moves while its mean confidence falls; a frame whose mean confidence drops below the running mean / 1.065
    is re-seeded through the keyframe graph. The confidence baseline is in the snapshot, so a resumed stream decides
    the same."""
    clip = generate_clip(33, 64, 128, 6)
    runner = StreamRunner.open(tiny_bundle.bundle)
    real_step = runner.sessions.run_step
    dim = {"factor": 1.0}
    runner.sessions.run_step = lambda *args: dataclasses.replace(
        real_step(*args), confidence=real_step(*args).confidence * dim["factor"])
    for i in range(3):
        runner.step(clip.left[i], clip.right[i])
    assert runner.stats.keyframe_reasons.get("lost track", 0) == 0, runner.stats.keyframe_reasons
    twin = StreamRunner.open(tiny_bundle.bundle)
    twin.restore(runner.snapshot())
    assert twin.policy.baseline_confidence == pytest.approx(runner.policy.baseline_confidence)
    dim["factor"] = 0.9  # the photometric error as before, the confidence 10 % lower: 1 / 0.9 > 1.065
    runner.step(clip.left[3], clip.right[3])
    assert runner.stats.keyframe_frames[-1] == (3, "lost track")
    dim["factor"] = 0.97  # within the running mean's reach: kept
    runner.step(clip.left[4], clip.right[4])
    assert runner.stats.keyframe_frames[-1] == (3, "lost track")


@pytest.mark.parametrize(
    "left, right, message",
    [
        (np.zeros((64, 128, 3), np.float64), None, "must be uint8 or float32"),
        (np.zeros((64, 128, 3), np.int16), None, "must be uint8 or float32"),
        (np.zeros((64, 128, 4), np.uint8), None, r"must be HxWx3 RGB, got shape \(64, 128, 4\)"),
        (np.zeros((64, 128), np.uint8), None, "must be HxWx3 RGB"),
        (np.zeros((0, 128, 3), np.uint8), None, "is empty"),
        (np.zeros((64, 128, 3), np.uint8), np.zeros((64, 96, 3), np.uint8), r"differ in size"),
        ([[1, 2, 3]], None, "must be a numpy array"),
        (np.full((64, 128, 3), 0.8, np.float32), None, r"values up to 0.8: frames are 0..255"),
    ],
)
def test_bad_input_raises_and_keeps_state(tiny_bundle, clip, left, right, message):
    runner = StreamRunner.open(tiny_bundle.bundle)
    runner.step(clip.left[0], clip.right[0])
    state, frames = runner._state.copy(), runner.stats.frames
    with pytest.raises(ValueError, match=message):
        runner.step(left, left if right is None else right)
    np.testing.assert_array_equal(runner._state, state)
    assert runner.stats.frames == frames
    assert runner.stats.keyframes == 1  # the next good frame continues the recursion
    runner.step(clip.left[1], clip.right[1])
    assert runner.stats.keyframes == 1


def test_a_new_stream_gives_what_a_freshly_opened_runner_gives(tiny_bundle, clip):
    used = StreamRunner.open(tiny_bundle.bundle, keyframe_every=3)
    for index in range(len(clip)):
        used.step(clip.left[index], clip.right[index])
    used.new_stream()
    fresh = StreamRunner.open(tiny_bundle.bundle, keyframe_every=3)
    for index in reversed(range(len(clip))):
        np.testing.assert_array_equal(used.step(clip.left[index], clip.right[index]), fresh.step(clip.left[index], clip.right[index]))
    assert used.stats.keyframe_frames == fresh.stats.keyframe_frames and used.stats.frames == len(clip)


def test_smaller_frames_are_padded_and_larger_ones_resized(tiny_bundle, clip):
    runner = StreamRunner.open(tiny_bundle.bundle)
    out = runner.step(clip.left[0][:50, :100], clip.right[0][:50, :100])
    assert out.shape == (50, 100)
    big_l = np.repeat(np.repeat(clip.left[0], 2, 0), 2, 1)
    big_r = np.repeat(np.repeat(clip.right[0], 2, 0), 2, 1)
    big = runner.step(big_l, big_r)
    assert big.shape == (128, 256)
    base = StreamRunner.open(tiny_bundle.bundle).step(clip.left[0], clip.right[0])
    # The graph saw (about) the same picture, so disparity doubles with the width.
    assert np.median(big) == pytest.approx(2 * np.median(base), rel=0.05)


@pytest.mark.slow
def test_fit_scale_scales_smaller_frames_up_and_their_disparities_with_them(tiny_bundle, clip):
    import cv2

    full = StreamRunner.open(tiny_bundle.bundle).step(clip.left[0], clip.right[0])
    half = [cv2.resize(view, (64, 32), interpolation=cv2.INTER_AREA) for view in (clip.left[0], clip.right[0])]
    scaled = StreamRunner.open(tiny_bundle.bundle, fit="scale").step(*half)
    padded = StreamRunner.open(tiny_bundle.bundle).step(*half)
    assert scaled.shape == padded.shape == (32, 64)
    assert StreamRunner.open(tiny_bundle.bundle, fit="scale").geometry.place(32, 64) == (64, 128, 64, 128)
    assert StreamRunner.open(tiny_bundle.bundle).geometry.place(32, 64) == (32, 64, 64, 128)
    assert not np.allclose(scaled, padded, atol=0.05)
    # Scaled up, the graph sees the full picture again: half the width, half the disparities.
    assert np.median(scaled) == pytest.approx(np.median(full) / 2, rel=0.1)
    with pytest.raises(ValueError, match="fit must be one of pad, scale"):
        StreamRunner.open(tiny_bundle.bundle, fit="stretch")


def test_k_not_in_bundle_and_altered_bundle_are_refused(tiny_bundle, tmp_path):
    with pytest.raises(ValueError, match="K=4 is not in this bundle"):
        StreamRunner.open(tiny_bundle.bundle, k=4)
    copy = tmp_path / "b"
    shutil.copytree(tiny_bundle.bundle, copy)
    (copy / "runner.py").write_text("# altered\n")
    with pytest.raises(BundleChecksumError):
        StreamRunner.open(copy)


def test_external_seed_is_used_and_validated(tiny_bundle, clip):
    runner = StreamRunner.open(tiny_bundle.bundle)
    with pytest.raises(ValueError, match="non-finite"):
        runner.reset(initial_disparity=np.full((64, 128), np.nan))
    runner.reset(initial_disparity=clip.disparity[0])
    runner.step(clip.left[0], clip.right[0])
    assert runner.stats.keyframes == 0 and runner.stats.external_seeds == 1
    assert runner.stats.to_dict()["external_seeds"] == 1


def _edited_manifest(tiny_bundle, tmp_path, edit):
    copy = tmp_path / "edited"
    shutil.copytree(tiny_bundle.bundle, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    edit(manifest)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    return copy


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.pop("init_graph"), "'init_graph' None is not a keyframe graph"),
    (lambda m: m["input"].pop("padding_multiple"), "'input' must give a positive integer 'padding_multiple'"),
    (lambda m: m["graphs"]["recsm_k1"].pop("inputs"), "graph 'recsm_k1': 'inputs' must list ports"),
    (lambda m: m["graphs"]["recsm_k1"].update(k="one"), "has k = 'one'"),
    (lambda m: m["files"].update({"init.onnx": 5}), "'files' entry 'init.onnx' must be a table"),  # issue 36.15
])
def test_a_manifest_missing_a_key_is_a_bundle_error(tiny_bundle, tmp_path, edit, message):
    from recsm_export.runtime.runner import BundleSchemaError

    with pytest.raises(BundleSchemaError, match=message):
        StreamRunner.open(_edited_manifest(tiny_bundle, tmp_path, edit))


def test_input_shapes_edited_in_the_manifest_are_caught_at_open(tiny_bundle, tmp_path):
    from recsm_export.runtime.runner import BundleSchemaError

    def edit(manifest):
        for graph in manifest["graphs"].values():
            for port in graph["inputs"]:
                port["shape"] = [1, port["shape"][1], 128, 256]

    with pytest.raises(BundleSchemaError, match="declares inputs .* its ONNX file has"):
        StreamRunner.open(_edited_manifest(tiny_bundle, tmp_path, edit))


def test_one_runner_shared_by_two_threads_raises_and_separate_runners_work(tiny_bundle, clip):
    import threading

    shared = StreamRunner.open(tiny_bundle.bundle, k=1)
    entered, release = threading.Event(), threading.Event()
    original = shared._step

    def slow_step(left, right):  # holds the runner while the other thread tries it
        entered.set()
        release.wait(30)
        return original(left, right)

    shared._step = slow_step
    worker = threading.Thread(target=lambda: shared.step(clip.left[0], clip.right[0]))
    worker.start()
    assert entered.wait(30)
    with pytest.raises(RuntimeError, match="one runner serves one stream from one thread at a time"):
        shared.step(clip.left[1], clip.right[1])
    release.set()
    worker.join()
    assert shared.stats.frames == 1 and shared.stats.keyframes == 1  # the state is the first thread's, intact

    results, errors = {}, []

    def own_stream(name):
        try:
            runner = StreamRunner.open(tiny_bundle.bundle, k=1)
            results[name] = [runner.step(l, r) for l, r in zip(clip.left, clip.right)]
        except Exception as error:  # reported below
            errors.append(error)

    threads = [threading.Thread(target=own_stream, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for frames in results.values():
        for got, expected in zip(frames, results[0]):
            np.testing.assert_array_equal(got, expected)


def test_a_seed_that_sends_every_match_outside_the_frame_counts_as_lost_track(tiny_bundle, clip):
    """Issue 36.7: with no pixel's match inside, the photometric check has no evidence; it must not switch itself off."""
    runner = StreamRunner.open(tiny_bundle.bundle)
    runner.reset(initial_disparity=np.full((64, 128), 127.0, np.float32))  # within the frame's width, every match outside
    runner.step(clip.left[0], clip.right[0])
    assert runner.stats.keyframe_frames[-1] == (0, "lost track")
    assert runner.policy.baseline_error is None or np.isfinite(runner.policy.baseline_error)
    with pytest.raises(ValueError, match=r"values up to 3e\+38 px: a disparity lies within \+-128 px"):
        runner.reset(initial_disparity=np.full((64, 128), 3e38, np.float32))  # issue 36.16: refused at the door
    runner.step(clip.left[1], clip.right[1])  # and the runner still works


@pytest.mark.parametrize("value", [255000.0, -3.0, 255.5])
def test_float_frames_outside_0_to_255_are_refused(tiny_bundle, clip, value):
    """Issue 36.9: the README says float frames are 0..255."""
    runner = StreamRunner.open(tiny_bundle.bundle)
    frame = clip.left[0].astype(np.float32)
    frame[0, 0, 0] = value
    with pytest.raises(ValueError, match="left frame is float32 with values from .*: frames are 0..255; clip or rescale"):
        runner.step(frame, clip.right[0].astype(np.float32))
    assert runner.stats.frames == 0
    runner.step(clip.left[0].astype(np.float32), clip.right[0].astype(np.float32))  # 0..255 floats run


def test_a_snapshot_that_is_not_one_is_refused_and_the_runner_stays_usable(tiny_bundle, clip):
    """Issue 36.16: restore validates at the door (no KeyError, no ONNX Runtime traceback later)."""
    runner = StreamRunner.open(tiny_bundle.bundle)
    runner.step(clip.left[0], clip.right[0])
    good = runner.snapshot()
    counters = json.loads(str(good["counters"]))
    bad = [
        ({}, "not a runner snapshot: it needs 'state' and 'counters'"),
        ({**good, "state": np.zeros((1, 1, 32, 64), np.float32)}, r"state is \(1, 1, 32, 64\), this bundle's graphs take \(1, 1, 64, 128\)"),
        ({**good, "state": np.full((1, 1, 64, 128), np.nan, np.float32)}, "non-finite"),
        ({**good, "counters": np.array("{")}, "not a runner snapshot"),
        ({**good, "counters": np.array(json.dumps({**counters, "frames": -5}))}, "a negative count"),
        ({**good, "counters": np.array(json.dumps({k: v for k, v in counters.items() if k != "keyframes"}))}, "'counters' must hold"),
    ]
    state = runner._state.copy()
    for snapshot, message in bad:
        with pytest.raises(ValueError, match=message):
            runner.restore(snapshot)
        np.testing.assert_array_equal(runner._state, state)
    runner.restore(good)
    runner.step(clip.left[1], clip.right[1])
    assert runner.stats.frames == 2


def test_a_non_finite_confidence_is_a_non_finite_output(clip, tmp_path):
    """Issue 56.6: a step whose confidence holds NaN is re-seeded through the keyframe graph, as one whose disparity
    does; a keyframe's own NaN pixels are given confidence 0 (never trusted) and said once in the warnings."""
    from .confidence_bundle import confidence_bundle

    runner = StreamRunner.open(confidence_bundle(tmp_path / "bundle"), threads=1)
    runner.step(clip.left[0], clip.right[0])
    real_step, real_keyframe = runner.sessions.run_step, runner.sessions.run_keyframe

    def with_nan(outputs):
        confidence = outputs.confidence.copy()
        confidence[..., :8, :8] = np.nan
        return dataclasses.replace(outputs, confidence=confidence)

    runner.sessions.run_step = lambda *args: with_nan(real_step(*args))
    runner.step(clip.left[1], clip.right[1])
    assert runner.stats.keyframe_frames[-1] == (1, "non-finite output") and np.all(np.isfinite(runner.confidence))
    runner.sessions.run_keyframe = lambda *args: with_nan(real_keyframe(*args))
    runner.step(clip.left[2], clip.right[2])
    assert np.all(runner.confidence[:8, :8] == 0) and np.all(np.isfinite(runner.confidence))
    assert sum("non-finite confidence" in w for w in runner.stats.warnings) == 1


def test_a_snapshot_without_the_confidence_baseline_is_refused_on_a_bundle_with_a_confidence(clip, tmp_path):
    """Issue 56.7: a snapshot from before the confidence baseline existed would leave the policy's confidence rule off
    at the next frame (a scene cut there unseen): restore refuses it and leaves the runner as it was."""
    from .confidence_bundle import confidence_bundle

    runner = StreamRunner.open(confidence_bundle(tmp_path / "bundle"), threads=1)
    for i in range(2):
        runner.step(clip.left[i], clip.right[i])
    snapshot = runner.snapshot()
    counters = json.loads(str(snapshot["counters"]))
    assert counters["baseline_confidence"] is not None
    older = {**snapshot, "counters": np.array(json.dumps({k: v for k, v in counters.items() if k != "baseline_confidence"}))}
    twin = StreamRunner.open(runner.bundle_dir, threads=1)
    with pytest.raises(ValueError, match="no baseline_confidence"):
        twin.restore(older)
    assert twin.stats.frames == 0 and twin.policy.pending_reason == "first frame"
    twin.restore(snapshot)
    assert twin.policy.baseline_confidence == pytest.approx(runner.policy.baseline_confidence)


def test_the_confidence_drop_is_the_one_derived_for_the_bundles_confidence():
    from recsm_export.runtime.keyframe_policy import CONFIDENCE_DROP, confidence_drop_for

    assert confidence_drop_for({"config": {"confidence_map": "analytic", "analytic": {"lost_track_drop": 1.008}}}) == 1.008
    assert confidence_drop_for({"config": {"confidence_map": "head", "analytic": {"lost_track_drop": 1.008}}}) == CONFIDENCE_DROP
    assert confidence_drop_for({"config": {}}) == confidence_drop_for({}) == CONFIDENCE_DROP  # bundles from before the field
