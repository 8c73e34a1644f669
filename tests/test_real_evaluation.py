"""recsm-eval on a real clip, the stability measurements, the comparison picture and the
contraction term of the training loss."""

import json

import cv2
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from recsm import RecSM, RecSMConfig, StepResult
from recsm.cli.evaluate import app as eval_app
from recsm.evaluation.closed_loop import filled_ground_truth, real_clip_report, run_closed_loop
from recsm.evaluation.figures import comparison_figure
from recsm.evaluation.stability import noisy_still_flicker, noisy_still_frames, perturbation_growth, static_convergence
from recsm.model.checkpoint import save_checkpoint
from recsm.training.synthetic_source import SyntheticSource
from recsm.training.trainer import TrainConfig, context_noise, sequence_loss


def test_seeded_closed_loop_starts_from_the_seed(tiny_model, small_clip):
    seed = filled_ground_truth(small_clip.disparity[0], small_clip.valid[0])
    predictions = run_closed_loop(tiny_model, small_clip, k=1, seed=seed)
    np.testing.assert_array_equal(predictions[0], seed)
    assert predictions.shape == small_clip.disparity.shape
    assert not np.array_equal(predictions[1], seed)


def test_filled_ground_truth_keeps_known_pixels_and_fills_holes():
    gt = np.full((32, 48), 20.0, np.float32)
    valid = np.ones_like(gt, bool)
    valid[10:14, 10:20] = False
    gt[~valid] = 0
    filled = filled_ground_truth(gt, valid)
    np.testing.assert_array_equal(filled[valid], gt[valid])
    assert np.allclose(filled[~valid], 20.0, atol=0.5)


def test_real_clip_report_scores_every_frame_and_sgbm(tiny_model, small_clip):
    report = real_clip_report(tiny_model, small_clip, [1, 3])
    names = set(report["summary"])
    assert names == {"recsm_k1", "recsm_k3", "recsm_k3_gt_seeded", "sgbm"}
    for row in report["summary"].values():
        assert len(row["d1_per_frame"]) == len(small_clip)
        assert row["d1"] == pytest.approx(np.mean(row["d1_per_frame"]))  # frame 0 included: the protocol's mean
    assert report["summary"]["recsm_k3_gt_seeded"]["d1_per_frame"][0] < 0.01


def test_stability_measures_respond_to_the_model(tiny_model, small_clip):
    growth = perturbation_growth(tiny_model, small_clip, k=3, amplitude=0.01)
    assert len(growth["p99_per_frame"]) == len(small_clip)
    assert 0 < growth["p99_per_frame"][0] <= 0.01  # frame 0: the seed's own noise
    static = static_convergence(tiny_model, small_clip, k=3, steps=4)
    assert len(static["change_p99_per_step"]) == 4 and static["change_p99_last"] >= 0

    class Doubling(torch.nn.Module):  # a step that doubles any difference in its context: must show growth
        cfg = tiny_model.cfg

        def keyframe(self, left, right):
            return torch.full_like(left[:, :1], 10.0)

        def step(self, left, right, previous, k=None):
            state = 2 * previous - 10.0
            return StepResult(state, state)

    grown = perturbation_growth(Doubling(), small_clip, amplitude=0.01)
    assert grown["p99_last"] > 0.01 * 2 ** (len(small_clip) - 2)


class ShowsMoreThanItsState(torch.nn.Module):
    """A step that keeps its state and shows it plus 1 px: a loop that fed back what it shows would climb."""

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg

    def keyframe(self, left, right):
        return torch.full_like(left[:, :1], 10.0)

    def step(self, left, right, previous, k=None):
        state = self.keyframe(left, right) if previous is None else previous
        return StepResult(state, state + 1.0)


def test_closed_loops_feed_back_the_state_and_score_what_is_shown(tiny_cfg, small_clip):
    model = ShowsMoreThanItsState(tiny_cfg)
    predictions = run_closed_loop(model, small_clip, k=3)
    np.testing.assert_allclose(predictions, 11.0)  # shown every frame, the keyframe's included; the state stays 10
    seeded = run_closed_loop(model, small_clip, k=3, seed=np.full(small_clip.disparity.shape[1:], 5.0, np.float32))
    assert seeded[0].max() == 5.0 and np.all(seeded[1:] == 6.0)  # frame 0 is the seed itself
    static = static_convergence(model, small_clip, k=3, steps=3)
    assert static["change_p99_per_step"] == [0.0] * 3
    growth = perturbation_growth(model, small_clip, k=3, amplitude=0.01)
    assert 0 < growth["p99_last"] <= 0.01  # shown = state + 1 carries the seed's noise unchanged


def test_noisy_still_frames_draw_fresh_sensor_noise_of_the_asked_size():
    image = np.full((40, 60, 3), 100, np.uint8)
    frames = noisy_still_frames(image, 4, 2.0, np.random.default_rng(0))
    assert frames.shape == (4, 40, 60, 3) and frames.dtype == np.uint8
    assert not np.array_equal(frames[0], frames[1])  # fresh noise per frame
    assert abs(frames.astype(float).std() - 2.0) < 0.2 and abs(frames.mean() - 100) < 0.1
    assert noisy_still_frames(np.full((4, 4, 3), 255, np.uint8), 2, 50.0, np.random.default_rng(0)).max() == 255  # clipped


def test_noisy_still_flicker_measures_what_moves_under_sensor_noise(small_clip):
    class Copies(torch.nn.Module):
        """A memoryless matcher that shows what it is given as the left image's green channel, scaled."""

        def __init__(self, cfg, scale):
            super().__init__()
            self.cfg, self.scale = cfg, scale

        def step(self, left, right, previous, k=None):
            shown = left[:, 1:2] * self.scale
            return StepResult(shown, shown)

    cfg = RecSMConfig.preset("tiny")
    quiet = noisy_still_flicker(Copies(cfg, 0.0), small_clip, sigma=2.0, frames=6, first_measured=3)
    assert quiet["recsm_p99_per_frame"] == [0.0] * 3 and len(quiet["sgbm_p99_per_frame"]) == 3
    loud = noisy_still_flicker(Copies(cfg, 1.0), small_clip, sigma=2.0, frames=6, first_measured=3)
    assert 4.0 < loud["recsm_p99_mean"] < 12.0  # |n1 - n2| of two N(0, 2) draws, rounded: p99 near 2.58 * 2 * sqrt(2)
    assert loud["sgbm_p99_per_frame"] == quiet["sgbm_p99_per_frame"]  # the same noise draws for both
    still = noisy_still_flicker(Copies(cfg, 1.0), small_clip, sigma=0.0, frames=4, first_measured=2)
    assert still["recsm_p99_mean"] == 0.0 and still["sgbm_p99_mean"] == 0.0  # no noise, a matcher without state is still
    with pytest.raises(ValueError, match="first_measured"):
        noisy_still_flicker(Copies(cfg, 1.0), small_clip, frames=4, first_measured=4)


def test_comparison_figure_is_written_whole(tmp_path, small_clip):
    path = comparison_figure(small_clip, small_clip.disparity, small_clip.disparity * 0, tmp_path / "fig.png",
                             scores={"recsm": [0.0] * len(small_clip), "sgbm": [1.0] * len(small_clip)})
    image = cv2.imread(str(path))
    h, w = small_clip.disparity.shape[1:]
    assert image.shape == (2 * h, 4 * w, 3)
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


@pytest.mark.slow
def test_consistency_term_adds_the_perturbed_step(tmp_path, tiny_cfg):
    source = SyntheticSource(2, 48, 96, 4, tmp_path / "cache", workers=1)
    batch = source.sample(np.random.default_rng(0), 2, (32, 64), 3)
    model = RecSM(tiny_cfg).train()

    def loss(weight):
        torch.manual_seed(1)
        return sequence_loss(model, batch, TrainConfig(k=3, own_output_probability=0.0, consistency_weight=weight),
                             np.random.default_rng(1)).item()

    assert loss(1.0) > loss(0.0)
    context = torch.zeros(1, 1, 16, 32)
    noisy = context_noise(context, 0.5)
    assert 0 < noisy.abs().max() <= 1.0 + 1e-6


@pytest.mark.slow
def test_recsm_eval_with_a_real_clip_writes_report_and_pictures(tmp_path, tiny_cfg):
    rng = np.random.default_rng(0)
    folder = tmp_path / "pair"
    folder.mkdir()
    # A stand-in for the Aloe files at their full size: textured views 40 px apart, known truth.
    base = cv2.resize(rng.uniform(0, 255, (139, 166, 3)).astype(np.float32), (1322, 1110), interpolation=cv2.INTER_CUBIC)
    base = np.clip(base + rng.normal(0, 20, base.shape), 0, 255).astype(np.uint8)
    cv2.imwrite(str(folder / "aloeL.jpg"), base[:, 40:])
    cv2.imwrite(str(folder / "aloeR.jpg"), base[:, :-40])
    cv2.imwrite(str(folder / "aloeGT.png"), np.full((1110, 1282), 40, np.uint8))
    torch.manual_seed(0)
    save_checkpoint(RecSM(tiny_cfg), tmp_path / "tiny.safetensors")
    out = tmp_path / "report" / "eval.json"
    result = CliRunner().invoke(eval_app, ["--checkpoint", str(tmp_path / "tiny.safetensors"), "--seeds", "900001", "--frames", "3",
                                           "--height", "64", "--width", "128", "--k", "1", "--threads", "2", "--aloe", str(folder),
                                           "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert report["real"]["aloe"]["frames"] == 30
    assert set(report["real"]["aloe"]["summary"]) == {"recsm_k1", "recsm_k1_gt_seeded", "sgbm"}
    assert set(report["stability"]) == {"aloe", "synthetic 900001"}
    assert all(len(row["noisy_still"]["recsm_p99_per_frame"]) == 10 for row in report["stability"].values())
    assert (out.parent / "eval-aloe.png").is_file() and (out.parent / "eval-synthetic-900001.png").is_file()
    missing = CliRunner().invoke(eval_app, ["--checkpoint", str(tmp_path / "tiny.safetensors"), "--aloe", str(tmp_path / "none")])
    assert missing.exit_code == 1 and "aloeL.jpg" in missing.output
