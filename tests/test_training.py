import json

import numpy as np
import pytest
import torch

from recsm import CheckpointError, RecSM, load_checkpoint
from recsm.checkpoint import read_checkpoint_metadata
from recsm.data.kitti import KittiFolder, KittiSource
from recsm.disparity_io import write_kitti_png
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


def test_one_training_step_lowers_the_loss_on_a_fixed_batch(tmp_path, tiny_cfg):
    torch.manual_seed(0)
    source = SyntheticSource(2, 48, 96, 4, tmp_path / "cache", workers=1)
    batch = source.sample(np.random.default_rng(0), 2, (32, 64), 3)
    model = RecSM(tiny_cfg).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)

    def loss_now():
        torch.manual_seed(1)  # the same context degradation each time
        return sequence_loss(model, batch, 3, np.random.default_rng(1), own_output_probability=0.0)

    before = loss_now()
    optimizer.zero_grad()
    before.backward()
    optimizer.step()
    after = loss_now()
    assert after.item() < before.item()


def test_context_iterations_feed_the_second_frame_its_own_output_iterated_on_the_first(tmp_path, tiny_cfg):
    source = SyntheticSource(2, 48, 96, 4, tmp_path / "cache", workers=1)
    batch = source.sample(np.random.default_rng(0), 2, (32, 64), 3)
    model = RecSM(tiny_cfg).train()
    calls, states, contexts, step, forward = [], [], [], model.step, model.forward

    def counting_step(left, right, prev_disp=None, k=None, **kwargs):
        calls.append((left, prev_disp))
        result = step(left, right, prev_disp, k=k, **kwargs)
        states.append(result.state)
        return result

    def recording_forward(left, right, prev_disp, k=None, **kwargs):
        contexts.append(prev_disp)
        return forward(left, right, prev_disp, k=k, **kwargs)

    model.step, model.forward = counting_step, recording_forward
    drawn = np.random.default_rng(1)
    drawn.random()  # the second frame's choice of context
    iterations = int(drawn.integers(0, 5))
    assert iterations > 0  # the seed is chosen so that the run iterates
    loss = sequence_loss(model, batch, 3, np.random.default_rng(1), own_output_probability=1.0, context_iterations=4)
    assert len(calls) == iterations
    assert all(torch.equal(left, batch.left[0]) for left, _ in calls)  # the first frame, again and again
    assert all(not prev.requires_grad for _, prev in calls)  # no gradient through the iterations
    assert torch.equal(contexts[0], states[-1])  # the second frame steps from the last iterate
    loss.backward()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())
    with pytest.raises(ValueError, match="--context-iterations"):
        train(tiny_train_config(tmp_path / "bad", 1, context_iterations=-1))


def test_resume_continues_exactly(tmp_path):
    straight = train(tiny_train_config(tmp_path / "a", 4), log=lambda m: None)
    train(tiny_train_config(tmp_path / "b", 4), log=lambda m: None, stop_after=2)
    # A state made for another model is refused, naming the field, and where the state predates a fixed term
    # (0 there), how to repeat the older run.
    with pytest.raises(CheckpointError, match=r"'upsample_guidance' is 2.0 there, 0.0 here$"):
        train(tiny_train_config(tmp_path / "b", 4, resume=True, upsample_guidance=0.0), log=lambda m: None)
    with pytest.raises(CheckpointError, match=r"'upsample_photometric' is 0.0 there, 32.0 here .*resume with --upsample-photometric 0"):
        train(tiny_train_config(tmp_path / "b", 4, resume=True, upsample_photometric=32.0), log=lambda m: None)
    with pytest.raises(CheckpointError, match=r"'keyframe_steps' is 0 there, 8 here .*resume with --keyframe-steps 0"):
        train(tiny_train_config(tmp_path / "b", 4, resume=True, keyframe_steps=8), log=lambda m: None)
    resumed = train(tiny_train_config(tmp_path / "b", 4, resume=True), log=lambda m: None)
    assert straight.steps_done == resumed.steps_done == 4
    a = load_checkpoint(straight.checkpoint).state_dict()
    b = load_checkpoint(resumed.checkpoint).state_dict()
    for name in a:
        torch.testing.assert_close(a[name], b[name], rtol=0, atol=0, msg=name)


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


def test_weight_average_is_the_mean_of_the_sampled_steps_and_resumes_exactly(tmp_path):
    # Validation every step keeps each step's weights, so the mean can be recomputed here.
    settings = dict(eval_every=1, checkpoint_every=1, average_from=2, average_every=2)
    straight = train(tiny_train_config(tmp_path / "a", 6, **settings), log=lambda m: None)
    assert straight.average_checkpoint == tmp_path / "a" / "model_average.safetensors"
    sampled = [load_checkpoint(tmp_path / "a" / f"model_step{s}.safetensors").state_dict() for s in (2, 4, 6)]
    average = load_checkpoint(straight.average_checkpoint).state_dict()
    last = load_checkpoint(straight.checkpoint).state_dict()
    assert any(not torch.equal(average[n], last[n]) for n in average if average[n].is_floating_point())
    for name, value in average.items():
        if value.is_floating_point():  # parameters and batch-norm statistics alike
            torch.testing.assert_close(value, torch.stack([s[name] for s in sampled]).mean(0), msg=name)
    # Before the first sampled step there is no average; each validation after it keeps one.
    assert not (tmp_path / "a" / "model_average_step1.safetensors").exists()
    assert (tmp_path / "a" / "model_average_step3.safetensors").exists()
    assert read_checkpoint_metadata(straight.average_checkpoint)["averaged_steps"] == "3"
    log = [json.loads(line) for line in (tmp_path / "a" / "train_log.jsonl").read_text().splitlines()]
    assert "validation_average" not in log[0] and "validation_average" in log[-1]

    train(tiny_train_config(tmp_path / "b", 6, **settings), log=lambda m: None, stop_after=3)
    resumed = train(tiny_train_config(tmp_path / "b", 6, resume=True, **settings), log=lambda m: None)
    b = load_checkpoint(resumed.average_checkpoint).state_dict()
    for name in average:
        torch.testing.assert_close(average[name], b[name], rtol=0, atol=0, msg=name)

    no_average = train(tiny_train_config(tmp_path / "c", 1), log=lambda m: None)
    assert no_average.average_checkpoint is None and not (tmp_path / "c" / "model_average.safetensors").exists()
    with pytest.raises(ValueError, match=r"--average-from must lie in 0\.\.5"):
        train(tiny_train_config(tmp_path / "d", 6, average_from=6), log=lambda m: None)
    with pytest.raises(ValueError, match="--average-every must be 1 or more"):
        train(tiny_train_config(tmp_path / "d", 6, average_from=1, average_every=0), log=lambda m: None)


def test_a_crop_larger_than_the_generated_clips_is_refused_before_the_pool_is_made(tmp_path):
    with pytest.raises(ValueError, match=r"--crop 64 96 is larger than the generated clips \(--clip-size 48 96\)"):
        train(tiny_train_config(tmp_path / "run", 1, crop=(64, 96)), log=lambda m: None)
    assert not (tmp_path / "run" / "clip_cache").exists()
