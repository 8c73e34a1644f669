import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from recsm import RecSM
from recsm.checkpoint import save_checkpoint
from recsm.cli.compare import app
from recsm.data.synthetic import DEV_FLYING_SEEDS, DEV_ROAD_SEEDS
from recsm.data.texture_bank import TextureBank
from recsm.dev_set import DevSetConfig, build_dev_clips, compare, score_checkpoint
from recsm.evaluation import run_closed_loop
from recsm.metrics import d1
from recsm.training.synthetic_source import training_seeds

SMALL = dict(flying_clips=3, road_clips=2, frames=3, height=64, width=128, stability_clips=1)


@pytest.fixture(scope="module")
def bank():
    rng = np.random.default_rng(0)
    return TextureBank([rng.integers(0, 256, (96, 160, 3), dtype=np.uint8) for _ in range(3)])


def tiny(tiny_cfg, seed: int) -> RecSM:
    torch.manual_seed(seed)
    return RecSM(tiny_cfg).eval()


def test_training_never_draws_a_dev_seed():
    # Base seed 6 starts its series at 600,035: 60,000 seeds run through the flying dev range.
    drawn = set(training_seeds(60_000, 6))
    assert not drawn & set(DEV_FLYING_SEEDS)
    assert not drawn & set(DEV_ROAD_SEEDS)


def test_dev_clips_are_reproducible_and_seen_through_a_camera(bank):
    cfg = DevSetConfig(**SMALL)
    first, second = build_dev_clips(cfg, bank), build_dev_clips(cfg, bank)
    assert [c.seed for c in first.flying] == list(DEV_FLYING_SEEDS[:3])
    assert [c.seed for c in first.road] == list(DEV_ROAD_SEEDS[:2])
    for a, b in zip(first.flying + first.road, second.flying + second.road):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    plain = build_dev_clips(DevSetConfig(**{**SMALL, "camera_effects": False}), bank)
    for seen, raw in zip(first.flying, plain.flying):
        assert not np.array_equal(seen.left, raw.left)  # the rig changed the images
        assert np.array_equal(seen.disparity, raw.disparity)  # and not the ground truth


def test_differences_are_paired_by_clip(tiny_cfg, bank):
    cfg = DevSetConfig(**SMALL)
    clips = build_dev_clips(cfg, bank)
    a, b = tiny(tiny_cfg, 0), tiny(tiny_cfg, 1)
    scores = [score_checkpoint("a", a, clips, cfg), score_checkpoint("b", b, clips, cfg),
              score_checkpoint("a again", a, clips, cfg)]
    comparison = compare(scores, cfg)
    assert comparison.flying[2].mean == 0 and comparison.flying[2].standard_error == 0
    # Each clip's figure is the closed loop's mean D1 over frames 1..N-1, and differences are taken clip by clip.
    expected = []
    for clip in clips.flying:
        per_model = []
        for model in (a, b):
            predictions = run_closed_loop(model, clip)
            per_model.append(np.mean([d1(predictions[i], clip.disparity[i], clip.valid[i]) for i in (1, 2)]))
        expected.append(100 * (per_model[1] - per_model[0]))
    assert comparison.flying[1].mean == pytest.approx(np.mean(expected))
    assert comparison.flying[1].standard_error == pytest.approx(np.std(expected, ddof=1) / np.sqrt(3))
    assert comparison.flying[1].worse_clips == sum(e > 0 for e in expected)
    assert len(scores[1].still_p99) == len(scores[1].seed_p99) == 1


def test_dev_set_settings_are_checked():
    with pytest.raises(ValueError, match="at least 2 frames"):
        DevSetConfig(frames=1)
    with pytest.raises(ValueError, match="stability_clips"):
        DevSetConfig(flying_clips=2, stability_clips=3)
    with pytest.raises(ValueError, match="at least one clip"):
        DevSetConfig(flying_clips=0, road_clips=0, stability_clips=0)


def test_recsm_compare_writes_the_report(tmp_path, tiny_cfg):
    paths = []
    for seed in (0, 1):
        paths.append(str(save_checkpoint(tiny(tiny_cfg, seed), tmp_path / f"m{seed}.safetensors")))
    out = tmp_path / "compare.json"
    small = ["--road-clips", "2", "--frames", "2", "--height", "64", "--width", "128", "--stability-clips", "0"]
    result = CliRunner().invoke(app, [*paths, "--flying-clips", "0", *small, "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert [c["name"] for c in report["checkpoints"]] == paths
    assert report["checkpoints"][0]["road_vs_first"]["mean"] == 0
    assert len(report["checkpoints"][1]["road_d1"]) == 2

    missing = CliRunner().invoke(app, [paths[0], str(tmp_path / "nothing.safetensors"), "--flying-clips", "0", *small])
    assert missing.exit_code == 1 and "nothing.safetensors" in missing.output
    no_bank = CliRunner().invoke(app, [paths[0], "--flying-clips", "2", *small])
    assert no_bank.exit_code == 1 and "--texture-bank" in no_bank.output
