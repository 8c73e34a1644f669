import json

import numpy as np
import pytest
import torch

from recsm import CheckpointError, RecSM, load_checkpoint
from recsm_export.files.disparity_io import write_kitti_png
from recsm.data.kitti import KittiFolder, KittiSource
from recsm.training.schedule import PaperSchedule
from recsm.training.synthetic_source import SyntheticSource
from recsm.training.trainer import TrainConfig, sequence_loss, train


def tiny_train_config(out, steps, **overrides) -> TrainConfig:
    settings = dict(preset="tiny", k=3, steps=steps, batch_size=2, crop=(32, 64), out=str(out), pool_clips=2,
                    clip_size=(48, 96), clip_frames=4, eval_every=1000, checkpoint_every=2, eval_frames=2)
    settings.update(overrides)
    return TrainConfig(**settings)


def test_paper_schedule_shape():
    s = PaperSchedule(700)
    assert s.lr(0) == pytest.approx(5.8e-5)
    assert s.lr(10) == pytest.approx(4e-4)
    assert s.lr(299) == pytest.approx(4e-4)
    assert s.lr(500) == pytest.approx(4e-4 + (2e-6 - 4e-4) * 200 / 400)
    assert s.lr(700) == pytest.approx(2e-6)


@pytest.mark.slow
def test_one_training_step_lowers_the_loss_on_a_fixed_batch(tmp_path, tiny_cfg):
    torch.manual_seed(0)
    source = SyntheticSource(2, 48, 96, 4, tmp_path / "cache", workers=1)
    batch = source.sample(np.random.default_rng(0), 2, (32, 64), 3)
    model = RecSM(tiny_cfg).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)

    def loss_now():
        torch.manual_seed(1)  # the same context degradation each time
        return sequence_loss(model, batch, TrainConfig(k=3, own_output_probability=0.0), np.random.default_rng(1))

    before = loss_now()
    optimizer.zero_grad()
    before.backward()
    optimizer.step()
    after = loss_now()
    assert after.item() < before.item()


@pytest.mark.slow
def test_resume_continues_exactly(tmp_path):
    straight = train(tiny_train_config(tmp_path / "a", 4), log=lambda m: None)
    train(tiny_train_config(tmp_path / "b", 4), log=lambda m: None, stop_after=2)
    # A state made for another model is refused, naming the field, and where the state predates a fixed term
    # (0 there), how to repeat the older run.
    with pytest.raises(CheckpointError, match=r"'upsample_guidance' is 2.0 there, 0.0 here$"):
        train(tiny_train_config(tmp_path / "b", 4, resume=True, upsample_guidance=0.0), log=lambda m: None)
    with pytest.raises(CheckpointError, match=r"'upsample_photometric' is 0.0 there, 32.0 here .*resume with --upsample-photometric 0"):
        train(tiny_train_config(tmp_path / "b", 4, resume=True, upsample_photometric=32.0), log=lambda m: None)
    resumed = train(tiny_train_config(tmp_path / "b", 4, resume=True), log=lambda m: None)
    assert straight.steps_done == resumed.steps_done == 4
    a = load_checkpoint(straight.checkpoint).state_dict()
    b = load_checkpoint(resumed.checkpoint).state_dict()
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=0, msg=name)


@pytest.mark.slow
def test_resume_without_state_and_truncated_state_are_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no training state"):
        train(tiny_train_config(tmp_path / "none", 2, resume=True), log=lambda m: None)
    result = train(tiny_train_config(tmp_path / "c", 2), log=lambda m: None)
    state = tmp_path / "c" / "train_state.safetensors"
    state.write_bytes(state.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="cannot read training state"):
        train(tiny_train_config(tmp_path / "c", 4, resume=True), log=lambda m: None)
    weights = result.checkpoint
    weights.write_bytes(weights.read_bytes()[:-100])
    with pytest.raises(CheckpointError, match="model.safetensors"):
        load_checkpoint(weights)


def _fake_kitti(root, frames=2, h=40, w=80):
    import cv2

    rng = np.random.default_rng(0)
    for sub in ("image_2", "image_3", "disp_occ_0", "disp_pre"):
        (root / sub).mkdir(parents=True)
    for i in range(frames):
        name = f"{i:06d}_10.png"
        for sub in ("image_2", "image_3"):
            cv2.imwrite(str(root / sub / name), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        write_kitti_png(root / "disp_occ_0" / name, np.full((h, w), 5.0 + i))
        write_kitti_png(root / "disp_pre" / name, np.full((h, w), 4.0 + i))
    # A frame without disp_pre is skipped, not an error.
    cv2.imwrite(str(root / "image_2" / "000009_10.png"), np.zeros((h, w, 3), np.uint8))


def test_kitti_loader_on_a_fake_folder(tmp_path):
    _fake_kitti(tmp_path / "kitti")
    folder = KittiFolder(tmp_path / "kitti")
    assert folder.names == ["000000_10.png", "000001_10.png"]
    sample = folder[1]
    assert sample.left.shape == (40, 80, 3) and sample.disparity[0, 0] == 6.0 and sample.previous[0, 0] == 5.0
    batch = KittiSource(tmp_path / "kitti").sample(np.random.default_rng(0), 3, (32, 64), 1)
    assert batch.left.shape == (1, 3, 3, 32, 64) and batch.context.shape == (3, 1, 32, 64)
    # Training runs on it end to end.
    train(tiny_train_config(tmp_path / "run", 1, data="kitti", data_root=str(tmp_path / "kitti")), log=lambda m: None)
    with pytest.raises(ValueError, match="neither image_2"):
        KittiFolder(tmp_path / "run")


@pytest.mark.slow
def test_init_from_starts_a_fine_tune_from_given_weights(tmp_path):
    first = train(tiny_train_config(tmp_path / "first", 2), log=lambda m: None)
    messages = []
    second = train(tiny_train_config(tmp_path / "second", 1, init_from=str(first.checkpoint)), log=messages.append)
    assert any("initialised from" in m for m in messages) and second.steps_done == 1
    # The upsampler's fixed terms have no weights: a fine-tune may switch them, and the checkpoint records what it trained.
    switched = train(tiny_train_config(tmp_path / "switched", 1, init_from=str(first.checkpoint), upsample_guidance=0.0,
                                       upsample_photometric=32.0), log=lambda m: None)
    assert load_checkpoint(first.checkpoint).cfg.upsample_guidance > 0 and load_checkpoint(switched.checkpoint).cfg.upsample_guidance == 0
    assert load_checkpoint(first.checkpoint).cfg.upsample_photometric == 0 and load_checkpoint(switched.checkpoint).cfg.upsample_photometric == 32
    # A K=2 model has no place for the third SCS of a K=3 checkpoint.
    with pytest.raises(CheckpointError, match=r"'mrems\.2\.[a-z0-9.]+' has no place in this model"):
        train(tiny_train_config(tmp_path / "third", 1, k=2, init_from=str(first.checkpoint)), log=lambda m: None)
    with pytest.raises(ValueError, match="cannot be combined with --resume"):
        train(tiny_train_config(tmp_path / "second", 2, resume=True, init_from=str(first.checkpoint)), log=lambda m: None)


@pytest.mark.slow
def test_train_only_changes_the_named_modules_and_leaves_the_rest_exact(tmp_path):
    first = train(tiny_train_config(tmp_path / "first", 1), log=lambda m: None)
    messages = []
    second = train(tiny_train_config(tmp_path / "second", 2, init_from=str(first.checkpoint), reinitialise=("mrems.2",),
                                     train_only=("mrems.1", "mrems.2")), log=messages.append)
    assert any(m.endswith("; reinitialised: mrems.2") for m in messages)
    before, after = load_checkpoint(first.checkpoint).state_dict(), load_checkpoint(second.checkpoint).state_dict()
    # Running statistics included: the frozen batch norms of SCS 1, the backbone and the keyframe head are untouched.
    changed = {name for name in before if not torch.equal(before[name], after[name])}
    assert changed and all(name.startswith(("mrems.1.", "mrems.2.")) for name in changed)
    with pytest.raises(ValueError, match="no parameters under that name"):
        train(tiny_train_config(tmp_path / "third", 1, init_from=str(first.checkpoint), train_only=("mrem.1",)), log=lambda m: None)
    with pytest.raises(ValueError, match="needs --init-from"):
        train(tiny_train_config(tmp_path / "fourth", 1, reinitialise=("mrems.1",)), log=lambda m: None)


@pytest.mark.slow
def test_each_validated_step_keeps_its_weights_and_peak_lr_sets_the_plateau(tmp_path):
    result = train(tiny_train_config(tmp_path / "run", 4, eval_every=2, peak_lr=1e-4), log=lambda m: None)
    kept = sorted(p.name for p in (tmp_path / "run").glob("model_step*.safetensors"))
    assert kept == ["model_step2.safetensors", "model_step4.safetensors"]
    final, last = load_checkpoint(result.checkpoint).state_dict(), load_checkpoint(tmp_path / "run" / kept[-1]).state_dict()
    for name in final:
        torch.testing.assert_close(final[name], last[name], rtol=0, atol=0, msg=name)
    log = [json.loads(line) for line in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert max(row["lr"] for row in log) == pytest.approx(1e-4)
    with pytest.raises(ValueError, match="--peak-lr must be positive"):
        train(tiny_train_config(tmp_path / "bad", 1, peak_lr=0.0), log=lambda m: None)


def test_a_crop_larger_than_the_generated_clips_is_refused_before_the_pool_is_made(tmp_path):
    with pytest.raises(ValueError, match=r"--crop 64 96 is larger than the generated clips \(--clip-size 48 96\)"):
        train(tiny_train_config(tmp_path / "run", 1, crop=(64, 96)), log=lambda m: None)
    assert not (tmp_path / "run" / "clip_cache").exists()


def test_recsm_train_takes_one_option_per_train_config_field(monkeypatch):
    import dataclasses
    from pathlib import Path

    from typer.testing import CliRunner

    import recsm.cli.train as cli
    from recsm.training.trainer import TrainResult

    seen = []
    monkeypatch.setattr(cli, "train", lambda cfg, **kwargs: seen.append(cfg) or TrainResult(0, 0.0, 0.0, Path("w")))
    result = CliRunner().invoke(cli.app, ["--preset", "tiny", "--crop", "32", "64", "--init-from", "w.safetensors",
                                          "--reinitialise", "mrems.1", "--reinitialise", "dom", "--camera-effects", "--peak-lr", "1e-4"])
    assert result.exit_code == 0, result.output
    assert seen == [TrainConfig(preset="tiny", crop=(32, 64), init_from="w.safetensors", reinitialise=("mrems.1", "dom"),
                                camera_effects=True, peak_lr=1e-4)]
    import typer

    options = {name for param in typer.main.get_command(cli.app).params for name in param.opts}
    assert {f"--{f.name.replace('_', '-')}" for f in dataclasses.fields(TrainConfig)} <= options
    assert CliRunner().invoke(cli.app, ["--preset", "huge"]).exit_code == 2  # a bad value: typer's usage error
