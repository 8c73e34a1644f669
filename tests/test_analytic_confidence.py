"""The analytic confidence (recsm/model/analytic_confidence.py): the graph computes the map a numpy reference does,
and the study that chooses the shipped confidence runs end to end."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from recsm import RecSM, RecSMConfig
from recsm.evaluation.confidence_families import (FAMILIES, FamilyStudyConfig, dev_seeds, fit_families, network_digest,
                                                  right_view_occlusion, run_study)
from recsm.model.analytic_confidence import SCORE_FLOOR, AnalyticConfidenceConfig, analytic_confidence
from recsm.model.checkpoint import save_checkpoint
from recsm_export.export.graphs import step_spec
from recsm_export.export.torch_to_onnx import export_graph


def reference_box(x: np.ndarray, window: int) -> np.ndarray:
    """Mean over the part of the window inside the image, by loops."""
    h, w = x.shape
    half = window // 2
    out = np.empty_like(x)
    for y in range(h):
        for c in range(w):
            out[y, c] = x[max(0, y - half):y + half + 1, max(0, c - half):c + half + 1].mean()
    return out


def reference_map(left, right, disparity, cfg: AnalyticConfidenceConfig) -> np.ndarray:
    """left/right [H, W, 3] 0..255, disparity [H, W]: the map as its docstring defines it, one pixel at a time."""
    h, w = disparity.shape
    warped = np.zeros_like(right)
    for y in range(h):
        for x in range(w):
            position = x - disparity[y, x]
            x0 = int(np.floor(position))
            t = position - x0
            sample = lambda c: right[y, c] if 0 <= c <= w - 1 else 0.0  # outside reads 0
            warped[y, x] = sample(x0) * (1 - t) + sample(x0 + 1) * t
    e = reference_box(np.abs(left - warped).mean(axis=2), cfg.window)
    padded = np.pad(disparity, ((0, 1), (0, 1)), mode="edge")
    g = reference_box(np.abs(padded[:-1, 1:] - disparity) + np.abs(padded[1:, :-1] - disparity), cfg.window)
    if cfg.normalise == "frame":
        score = e / e.mean() + g / g.mean()
    else:
        score = e / cfg.photometric_scale + g / cfg.gradient_scale
    log_score = np.log(SCORE_FLOOR + score)
    return 1 / (1 + np.exp(-(cfg.logit_offset + cfg.logit_scale * log_score + cfg.frame_logit_scale * log_score.mean())))


@pytest.fixture()
def frame():
    rng = np.random.default_rng(3)
    left = rng.uniform(0, 255, (24, 40, 3))
    right = np.roll(left, -3, axis=1) + rng.normal(0, 4, left.shape)
    disparity = 3 + rng.uniform(-1, 1, (24, 40))
    disparity[:, 20:] += 6  # a depth edge, and matches beyond the view's left border
    disparity[:, :2] = 5
    return left, right, disparity


@pytest.mark.parametrize("normalise, frame_logit_scale", [("fixed", 0.0), ("frame", 0.0), ("fixed", -0.6)])
def test_the_torch_map_equals_the_numpy_reference(frame, normalise, frame_logit_scale):
    left, right, disparity = frame
    cfg = AnalyticConfidenceConfig(window=5, normalise=normalise, photometric_scale=6.0, gradient_scale=0.7, logit_scale=-1.3,
                                   logit_offset=0.4, frame_logit_scale=frame_logit_scale)
    as_tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32)).permute(2, 0, 1)[None]
    got = analytic_confidence(as_tensor(left), as_tensor(right), torch.from_numpy(disparity.astype(np.float32))[None, None], cfg)
    np.testing.assert_allclose(got[0, 0].numpy(), reference_map(left, right, disparity.astype(np.float32), cfg), atol=2e-5)


def test_the_step_graphs_confidence_is_the_analytic_map_of_its_disparity(tmp_path):
    """Exported as a bundle exports it: ONNX Runtime's confidence output is the reference map of its own disp output."""
    analytic = AnalyticConfidenceConfig(window=7, photometric_scale=9.0, gradient_scale=1.5, logit_scale=-1.1, logit_offset=1.2,
                                        frame_logit_scale=-0.4)
    torch.manual_seed(0)
    model = RecSM(RecSMConfig.preset("tiny", confidence_map="analytic", analytic=analytic)).eval()
    spec = step_spec(2).for_model(model)
    assert spec.output_names[-1] == "confidence"
    path = tmp_path / spec.file
    export_graph(model, spec, path, 17, 32, 64)
    rng = np.random.default_rng(1)
    left = rng.uniform(0, 255, (32, 64, 3)).astype(np.float32)
    right = np.roll(left, -4, axis=1)
    prev = np.full((1, 1, 32, 64), 4.0, np.float32)
    feeds = {"left": left.transpose(2, 0, 1)[None], "right": right.transpose(2, 0, 1)[None], "prev_disp": prev}
    outputs = dict(zip(spec.output_names, ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, feeds)))
    np.testing.assert_allclose(outputs["confidence"][0, 0], reference_map(left, right, outputs["disp"][0, 0], analytic), atol=1e-4)


def test_a_checkpoint_stored_before_the_analytic_map_loads_with_its_head():
    stored = RecSMConfig.preset("tiny").to_dict()
    del stored["confidence_map"], stored["analytic"]
    cfg = RecSMConfig.from_dict(stored)
    assert cfg.confidence_map == "head" and RecSM(cfg).has_confidence


def test_bad_analytic_settings_are_refused_naming_them():
    with pytest.raises(ValueError, match="window"):
        AnalyticConfidenceConfig(window=4)
    with pytest.raises(ValueError, match="confidence_map"):
        RecSMConfig.preset("tiny", confidence_map="learned")


def test_occlusion_is_what_a_nearer_surface_hides_in_the_right_view():
    gt = np.full((1, 12), 2.0)
    gt[0, 6:] = 5.0  # nearer from column 6: its pixels land 3 columns further left, over columns 4..5's matches
    occluded = right_view_occlusion(gt)
    assert occluded[0].tolist() == [False] * 3 + [True] * 3 + [False] * 6


def test_a_refit_of_the_maps_constants_keeps_the_studys_tables_and_a_changed_weight_does_not():
    torch.manual_seed(0)
    model = RecSM(RecSMConfig.preset("tiny")).eval()
    refit = RecSM(dataclasses.replace(model.cfg, confidence_map="analytic", analytic=AnalyticConfidenceConfig(photometric_scale=3.0)))
    refit.load_state_dict(model.state_dict())
    assert network_digest(refit) == network_digest(model)
    with torch.no_grad():
        next(refit.parameters()).add_(1e-3)
    assert network_digest(refit) != network_digest(model)
    other = RecSM(dataclasses.replace(model.cfg, max_disparity=model.cfg.max_disparity + 16)).eval()
    other.load_state_dict(model.state_dict())
    assert network_digest(other) != network_digest(model)  # the network's own configuration counts


def test_a_family_is_judged_by_fits_that_never_saw_its_scenes():
    # matched-rig shows flying-photo's scenes through another rig: neither is fitted on the other
    assert dev_seeds("matched-rig", 3) == dev_seeds("flying-photo", 3)
    assert "flying-photo" not in fit_families("matched-rig") and "matched-rig" not in fit_families("flying-photo")
    assert "dead-leaves" not in fit_families("dead-leaves-matched")
    assert set(fit_families("crowded")) == set(FAMILIES) - {"crowded"}
    assert len({s for f in FAMILIES if f not in ("matched-rig", "dead-leaves-matched") for s in dev_seeds(f, 10)}) == 70


@pytest.mark.slow
def test_the_choosing_rule_runs_on_a_tiny_configuration(tmp_path):
    torch.manual_seed(0)
    checkpoint = tmp_path / "tiny.safetensors"
    save_checkpoint(RecSM(RecSMConfig.preset("tiny", confidence_map="analytic")).eval(), checkpoint, {})  # ships the map, keeps a head
    cfg = FamilyStudyConfig(out=str(tmp_path / "study"), checkpoint=str(checkpoint), texture_bank=None, clips=1, calibration_clips=1,
                            frames=2, height=32, width=64, max_fit_pixels=5000)
    report = run_study(cfg, log=lambda m: None)
    stored = json.loads((tmp_path / "study" / "report.json").read_text())
    assert set(stored["families"]) == set(FAMILIES) and stored["choice"] == report["choice"]
    # the rule as written: a learned design only where it beats the analytic map (as the study calibrates it) on every family
    for name in ("head", "head+analytic"):
        beats = all(row["ause"][name] < row["ause"]["analytic"] for row in stored["families"].values())
        assert stored["learned_beats_analytic_on_every_family"][name] == beats
    assert (stored["choice"] == "analytic") == (not any(stored["learned_beats_analytic_on_every_family"].values()))
    AnalyticConfidenceConfig(**stored["analytic"]["chosen"])  # what it chose is a valid configuration
    assert all(0 <= row["ece_shipped"] <= 1 for row in stored["families"].values())  # the checkpoint's own map, family by family
    # Real ground truth scores occluded pixels and those outside the right view; the default set does too, from the
    # same cached tables as the set of pixels seen in both views
    visible = run_study(dataclasses.replace(cfg, pixels="visible", out=str(tmp_path / "visible")), log=lambda m: None)
    assert all(report["families"][f]["pixels"] > visible["families"][f]["pixels"] for f in FAMILIES)
    hidden = lambda study: sum(study["families"][f]["taxonomy"][c]["share_of_pixels"] for f in FAMILIES for c in ("occluded", "outside"))
    assert hidden(report) > 2 * hidden(visible)


HEAD_BUNDLE = Path(__file__).parent / "data" / "head-bundle"  # exported at f2f9800: its confidence is the learned head's


def test_a_bundle_exported_before_the_analytic_map_runs_with_its_own_confidence(tmp_path):
    """Its graphs' confidence output is what the runner gives, as the bundle's own runner.py gives it."""
    from recsm.data.synthetic import generate_clip
    from recsm_export.runtime import StreamRunner

    clip = generate_clip(900_007, 32, 64, 3)
    runner = StreamRunner.open(HEAD_BUNDLE, threads=1)
    assert runner.manifest.schema_version == 3 and runner.has_confidence
    assert runner.manifest.model["config"].get("confidence_map") is None  # written before the field existed
    for left, right in zip(clip.left, clip.right):
        runner.step(left, right)
    session = ort.InferenceSession(str(HEAD_BUNDLE / "recsm_k1.onnx"), providers=["CPUExecutionProvider"])
    feeds = {"left": clip.left[-1].astype(np.float32).transpose(2, 0, 1)[None],
             "right": clip.right[-1].astype(np.float32).transpose(2, 0, 1)[None]}
    first = StreamRunner.open(HEAD_BUNDLE, threads=1)
    for left, right in zip(clip.left[:-1], clip.right[:-1]):
        first.step(left, right)
    feeds["prev_disp"] = first.sessions.state_to_host(first._state)
    outputs = dict(zip([o.name for o in session.get_outputs()], session.run(None, feeds)))
    np.testing.assert_allclose(runner.confidence, outputs["confidence"][0, 0], atol=1e-6)


def test_the_study_ranks_the_analytic_map_most_confident_where_its_score_is_lowest():
    """A table whose wrong pixels are exactly those the right view disagrees with: the analytic map ranks it perfectly."""
    from recsm.evaluation.confidence_families import PixelTable, analytic_ause

    rng = np.random.default_rng(0)
    e = rng.uniform(0, 40, 10_000).astype(np.float32)
    wrong = e > 30
    zeros = np.zeros_like(e)
    everywhere = np.ones(e.size, bool)
    table = PixelTable(wrong, zeros, e, zeros, e / e.mean(), zeros, zeros, np.zeros(e.size, np.int8), everywhere, everywhere,
                       np.zeros(e.size, np.int32))
    assert analytic_ause(table, "fixed", (10.0, 1.0)) < 1e-3
    assert analytic_ause(table, "frame", (10.0, 1.0)) < 1e-3


def test_the_maps_warp_gives_the_networks_warp_values():
    from recsm.model.analytic_confidence import warp_image_horizontal
    from recsm.model.warp import warp_horizontal

    torch.manual_seed(2)
    image, disparity = torch.rand(1, 3, 8, 30) * 255, torch.rand(1, 1, 8, 30) * 40 - 5  # matches off both borders too
    assert torch.equal(warp_image_horizontal(image, disparity), warp_horizontal(image, disparity))
