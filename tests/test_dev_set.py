import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from recsm import RecSM
from recsm.cli.compare import app
from recsm.data.synthetic import DEV_FLYING_SEEDS, DEV_ROAD_SEEDS, is_held_out_seed
from recsm.data.texture_bank import TextureBank
from recsm.evaluation.closed_loop import run_closed_loop
from recsm.evaluation.dev_set import DevSetConfig, compare, dev_clips, paired_difference, score_checkpoints
from recsm_export.metrics.stereo import d1
from recsm.model.checkpoint import SHIPPED_CHECKPOINT, load_checkpoint, save_checkpoint
from recsm.training.synthetic_source import training_seeds

SMALL = dict(flying_clips=3, road_clips=2, frames=3, height=64, width=128, stability_clips=1)


@pytest.fixture(scope="module")
def bank():
    rng = np.random.default_rng(0)
    return TextureBank([rng.integers(0, 256, (96, 160, 3), dtype=np.uint8) for _ in range(3)])


def tiny(tiny_cfg, seed: int) -> RecSM:
    torch.manual_seed(seed)
    return RecSM(tiny_cfg).eval()


def test_dev_seeds_are_held_out_and_training_never_draws_them():
    for seeds in (DEV_FLYING_SEEDS, DEV_ROAD_SEEDS):
        assert is_held_out_seed(seeds[0]) and is_held_out_seed(seeds[-1])
        assert not is_held_out_seed(seeds[0] - 1) and not is_held_out_seed(seeds[-1] + 1)
    # Base seed 6 starts its series at 600,035: 60,000 seeds run through the flying dev range.
    drawn = set(training_seeds(60_000, 6))
    assert not drawn & set(DEV_FLYING_SEEDS)


@pytest.mark.slow
def test_dev_clips_are_reproducible_and_seen_through_a_camera(bank):
    cfg = DevSetConfig(**SMALL)
    first, second = list(dev_clips(cfg, bank)), list(dev_clips(cfg, bank))
    assert [(kind, c.seed) for kind, c in first] == ([("flying", s) for s in DEV_FLYING_SEEDS[:3]]
                                                     + [("road", s) for s in DEV_ROAD_SEEDS[:2]])
    for (_, a), (_, b) in zip(first, second):
        assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    plain = list(dev_clips(DevSetConfig(**{**SMALL, "camera_effects": False}), bank))
    for (_, seen), (_, raw) in zip(first[:3], plain[:3]):
        assert not np.array_equal(seen.left, raw.left)  # the rig changed the images
        assert np.array_equal(seen.disparity, raw.disparity)  # and not the ground truth


def test_paired_difference_takes_the_spread_of_the_differences():
    # D1 fractions -> differences in points: [0, +10, -10]; unpaired, the clips' own spread would be far larger.
    result = paired_difference(np.array([0.1, 0.3, 0.5]), np.array([0.1, 0.2, 0.6]))
    assert result.mean == pytest.approx(0.0)
    assert result.standard_error == pytest.approx(10 / np.sqrt(3))
    assert (result.clips, result.worse_clips, result.better_clips) == (3, 1, 1)
    assert paired_difference(np.array([0.2]), np.array([0.1])).standard_error is None
    with pytest.raises(ValueError, match="same clips"):
        paired_difference(np.array([0.1, 0.2]), np.array([0.1]))


@pytest.mark.slow
def test_every_checkpoint_is_scored_on_the_same_clips(tiny_cfg, bank):
    cfg = DevSetConfig(**SMALL)
    # The shipped weights against an untrained model: figures that differ from clip to clip.
    a, b = load_checkpoint(SHIPPED_CHECKPOINT), tiny(tiny_cfg, 1)
    scores = score_checkpoints({"a": a, "b": b, "a again": load_checkpoint(SHIPPED_CHECKPOINT)}, cfg, bank)
    comparison = compare(scores, cfg)
    assert comparison.flying[2].mean == 0 and comparison.flying[2].standard_error == 0
    # Each clip's figure is the closed loop's mean D1 over frames 1..N-1, and differences are taken clip by clip.
    expected = []
    for kind, clip in dev_clips(cfg, bank):
        if kind == "flying":
            per_model = []
            for model in (a, b):
                predictions = run_closed_loop(model, clip)
                per_model.append(np.mean([d1(predictions[i], clip.disparity[i], clip.valid[i]) for i in (1, 2)]))
            expected.append(100 * (per_model[1] - per_model[0]))
    assert np.std(expected) > 0  # the two models differ clip by clip, so the figures below say something
    assert comparison.flying[1].mean == pytest.approx(np.mean(expected))
    assert comparison.flying[1].standard_error == pytest.approx(np.std(expected, ddof=1) / np.sqrt(3))
    assert len(scores[1].still_p99) == len(scores[1].seed_p99) == 1
    assert len(scores[1].road_d1) == 2


def test_dev_set_settings_are_checked():
    with pytest.raises(ValueError, match="at least 2 frames"):
        DevSetConfig(frames=1)
    with pytest.raises(ValueError, match="stability clips are flying clips"):
        DevSetConfig(flying_clips=2, stability_clips=3)
    with pytest.raises(ValueError, match="at least one clip"):
        DevSetConfig(flying_clips=0, road_clips=0, stability_clips=0)


@pytest.mark.slow
def test_recsm_compare_writes_the_report(tmp_path, tiny_cfg):
    paths = []
    for seed in (0, 1):
        paths.append(str(save_checkpoint(tiny(tiny_cfg, seed), tmp_path / f"m{seed}.safetensors")))
    out = tmp_path / "compare.json"
    small = ["--road-clips", "2", "--frames", "2", "--height", "64", "--width", "128"]
    result = CliRunner().invoke(app, [*paths, "--flying-clips", "0", *small, "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert [c["name"] for c in report["checkpoints"]] == paths
    assert report["checkpoints"][0]["road_vs_first"]["mean"] == 0
    assert len(report["checkpoints"][1]["road_d1"]) == 2
    assert set(report["checkpoint_sha256"]) == set(paths)

    missing = CliRunner().invoke(app, [paths[0], str(tmp_path / "nothing.safetensors"), "--flying-clips", "0", *small])
    assert missing.exit_code == 1 and "nothing.safetensors" in missing.output
    no_bank = CliRunner().invoke(app, [paths[0], "--flying-clips", "2", *small])
    assert no_bank.exit_code == 1 and "--texture-bank" in no_bank.output
    not_a_bank = CliRunner().invoke(app, [paths[0], "--flying-clips", "2", *small, "--texture-bank", str(tmp_path)])
    assert not_a_bank.exit_code == 1 and "not a texture bank" in " ".join(not_a_bank.output.split())
    assert not (tmp_path / "bank.json").exists()  # nothing built in a folder the user named
    twice = CliRunner().invoke(app, [paths[0], paths[0], "--flying-clips", "0", *small])
    assert twice.exit_code == 1 and "named twice" in " ".join(twice.output.split())
    odd_size = CliRunner().invoke(app, [paths[0], "--flying-clips", "0", "--road-clips", "1", "--height", "60"])
    assert odd_size.exit_code == 1 and "multiples of" in " ".join(odd_size.output.split())
