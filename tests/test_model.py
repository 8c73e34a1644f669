import dataclasses
from collections import Counter

import pytest
import torch

from recsm import RecSM, RecSMConfig
from recsm.training.loss import recsm_loss

from .conftest import stereo_batch


@pytest.mark.parametrize("k", [1, 2, 3])
def test_forward_shapes_for_each_k(tiny_model, small_clip, k):
    left, right, disp = stereo_batch(small_clip)
    with torch.no_grad():
        out = tiny_model(left, right, disp, k=k)
    assert out.shape == (1, 1, 64, 128)
    assert torch.isfinite(out).all() and (out >= 0).all()


def test_keyframe_needs_only_images(tiny_model, small_clip):
    left, right, _ = stereo_batch(small_clip)
    with torch.no_grad():
        out = tiny_model.keyframe(left, right)
    assert out.shape == (1, 1, 64, 128)
    assert torch.isfinite(out).all()
    assert out.max() <= tiny_model.cfg.max_disparity + 1


def test_a_stored_config_of_a_removed_experiment_loads_only_at_the_shipped_value(tiny_cfg):
    stored = tiny_cfg.to_dict()
    assert RecSMConfig.from_dict({**stored, "dom_photometric": True, "dom_image_detail": False, "keyframe_steps": 0}) == tiny_cfg
    for name, value in (("dom_photometric", False), ("dom_image_detail", True), ("keyframe_steps", 8)):
        with pytest.raises(ValueError, match=f"{name}={value!r}: an experiment removed from the toolkit"):
            RecSMConfig.from_dict({**stored, name: value})


def test_residual_schedule_is_the_papers_and_repeats_beyond_three():
    cfg = RecSMConfig.preset("lite")
    assert cfg.num_scs == 3
    assert cfg.residual_ranges == ((4, 8, 16), (2, 4, 8), (1, 2, 4))
    deep = RecSM(RecSMConfig.preset("tiny", num_scs=5))
    assert [m.branches["large"].radius for m in deep.mrems] == [16, 8, 4, 4, 4]


def test_k1_equals_first_scs_of_full_forward(tiny_model, small_clip):
    left, right, disp = stereo_batch(small_clip, 1)
    with torch.no_grad():
        direct = tiny_model(left, right, disp, k=1)
        full, stages = tiny_model.forward_with_intermediates(left, right, disp)
    assert len(stages.scs) == 3
    torch.testing.assert_close(direct, stages.scs[0].dom)
    torch.testing.assert_close(full, stages.scs[-1].dom)


@pytest.mark.parametrize("image_blocks", [0, 4])
def test_one_dom_serves_every_scs_and_its_image_blocks_run_once_per_frame(tiny_cfg, image_blocks):
    model = RecSM(dataclasses.replace(tiny_cfg, dom_image_blocks=image_blocks)).eval()
    doms = [m for m in model.modules() if type(m).__name__ == "DOM"]
    assert len(doms) == 1
    dom, calls = doms[0], Counter()
    hooks = [dom.head.register_forward_hook(lambda *a: calls.update(["per SCS"]))]
    if image_blocks:
        hooks.append(dom.image_blocks.register_forward_hook(lambda *a: calls.update(["per frame"])))
    else:  # StereoNet's form: the image enters every SCS's head
        assert dom.image_blocks is None and dom.head[0].in_channels == 1 + 3 + 3
    x = torch.rand(1, 3, 64, 128) * 255
    with torch.no_grad():
        model(x, x, torch.full((1, 1, 64, 128), 4.0))
    for hook in hooks:
        hook.remove()
    assert calls == Counter({"per SCS": model.cfg.num_scs, **({"per frame": 1} if image_blocks else {})})
    with pytest.raises(ValueError, match="dom_image_blocks must be between 0 and len"):
        dataclasses.replace(tiny_cfg, dom_image_blocks=len(tiny_cfg.dom_dilations) + 1)


def assert_fixed_term_has_no_parameters_and_changes_the_output(cfg, field, clip):
    """A fixed term of the upsampler (cfg has it on): weights trained with or without it load into the other
    (strict), and it changes the output a user sees. Returns (model with it, model without it)."""
    torch.manual_seed(0)
    with_term = RecSM(cfg).eval()
    without = RecSM(dataclasses.replace(cfg, **{field: 0.0})).eval()
    without.load_state_dict(with_term.state_dict())
    left, right, disp = stereo_batch(clip)
    with torch.no_grad():
        assert (with_term.step(left, right, disp).shown - without.step(left, right, disp).shown).abs().max() > 1e-3
    return with_term, without


def test_upsample_guidance_adds_no_parameters_and_is_refused_without_a_convex_upsampler(tiny_cfg, small_clip):
    assert tiny_cfg.upsample_guidance > 0 and RecSMConfig.preset("lite").upsample_guidance > 0
    assert_fixed_term_has_no_parameters_and_changes_the_output(tiny_cfg, "upsample_guidance", small_clip)
    for refused in ({"dom_upsample": "bilinear"}, {"dom_stride": 1}):
        with pytest.raises(ValueError, match="upsample_guidance needs dom_upsample='convex' .* pass upsample_guidance=0 with them"):
            dataclasses.replace(tiny_cfg, **refused)
    for weight in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="upsample_guidance must be a finite number >= 0"):
            dataclasses.replace(tiny_cfg, upsample_guidance=weight)


@pytest.mark.slow
def test_upsample_photometric_shapes_only_what_a_user_sees_and_is_refused_without_a_coarse_state(tiny_cfg, small_clip):
    assert tiny_cfg.upsample_photometric == 0
    tiny_cfg = dataclasses.replace(tiny_cfg, upsample_photometric=32.0)
    matched, plain = assert_fixed_term_has_no_parameters_and_changes_the_output(tiny_cfg, "upsample_photometric", small_clip)
    left, right, disp = stereo_batch(small_clip)
    assert not matched.shows_state and plain.shows_state
    with torch.no_grad():
        # The recursion is the model without the term, bit for bit, keyframe path included: only the shown output differs.
        for prev in (disp, None):
            for k in (1, 3):
                mine, theirs = matched.step(left, right, prev, k=k), plain.step(left, right, prev, k=k)
                torch.testing.assert_close(mine.state, theirs.state, rtol=0, atol=0)
                torch.testing.assert_close(theirs.shown, theirs.state, rtol=0, atol=0)
                # (An untrained keyframe head gives a near-flat map: little for the term to choose between.)
                assert (mine.shown - mine.state).abs().max() > (1e-3 if prev is not None else 0)
        torch.testing.assert_close(matched(left, right, disp), plain(left, right, disp), rtol=0, atol=0)
        _, with_term = matched.forward_with_intermediates(left, right, disp)
        _, without = plain.forward_with_intermediates(left, right, disp)
    # Every SCS carries the shown output its K's graph would emit, beside the same state as without the term.
    assert len(with_term.scs) == 3
    for index, (scs_with, scs_without) in enumerate(zip(with_term.scs, without.scs)):
        torch.testing.assert_close(scs_with.mrem, scs_without.mrem, rtol=0, atol=0)
        torch.testing.assert_close(scs_with.dom, scs_without.dom, rtol=0, atol=0)
        assert scs_without.shown is None
        with torch.no_grad():
            torch.testing.assert_close(scs_with.shown, matched.step(left, right, disp, k=index + 1).shown)
    # At dom_stride 2 the DOM upsamples residuals, not the coarse estimate: nothing for the term to score.
    for refused in ({"recursion_state": "full"}, {"dom_upsample": "bilinear", "upsample_guidance": 0.0}, {"dom_stride": 2}):
        with pytest.raises(ValueError, match="upsample_photometric needs dom_upsample='convex', dom_stride=4 and recursion_state='coarse'"):
            dataclasses.replace(tiny_cfg, **refused)
    for weight in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="upsample_photometric must be a finite number >= 0"):
            dataclasses.replace(tiny_cfg, upsample_photometric=weight)


def test_gradients_reach_every_parameter(tiny_cfg, small_clip):
    torch.manual_seed(0)
    model = RecSM(tiny_cfg).train()
    left, right, disp = stereo_batch(small_clip, 1)
    valid = torch.from_numpy(small_clip.valid[1]).view(1, 1, 64, 128)
    _, out = model(left, right, stereo_batch(small_clip, 0)[2] + 1.5)
    _, key_out = model.keyframe(left, right)
    (recsm_loss(tiny_cfg, out, disp, valid) + recsm_loss(tiny_cfg, key_out, disp, valid)).backward()
    # The confidence head is trained on its own, on the frozen network (recsm-train-confidence): never by this loss.
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert missing and all(n.startswith("confidence_head.") for n in missing)


def test_the_confidence_head_reads_the_network_and_never_moves_the_disparity(tiny_cfg, small_clip):
    torch.manual_seed(0)
    model = RecSM(tiny_cfg).eval()
    left, right, _ = stereo_batch(small_clip, 1)
    prev = stereo_batch(small_clip, 0)[2] + 1.5
    with torch.no_grad():
        before = model.step(left, right, prev)
        for parameter in model.confidence_head.parameters():
            parameter.add_(torch.randn_like(parameter))
        after = model.step(left, right, prev)
    assert torch.equal(before.shown, after.shown) and torch.equal(before.state, after.state)
    assert not torch.equal(before.confidence, after.confidence)  # the weights do reach the confidence
    assert after.confidence.shape == before.shown.shape and 0 <= float(after.confidence.min()) <= float(after.confidence.max()) <= 1
    # And the head's output is a function of what the network computed: another previous disparity, another confidence.
    with torch.no_grad():
        moved = model.step(left, right, prev + 4.0)
    assert not torch.equal(moved.confidence, after.confidence)
    # Trained by the BCE against the D1 outcome, gradients reach every parameter of the head and none of the network.
    model.train()
    result = model.step(left, right, prev)
    result.confidence.mean().backward()
    reached = {n for n, p in model.named_parameters() if p.grad is not None and torch.any(p.grad != 0)}
    head = {n for n, _ in model.named_parameters() if n.startswith("confidence_head.")}
    # tiny shows its state (no photometric term), so the full-resolution cue |shown - state| is zero there.
    assert model.shows_state and reached == head  # the full-resolution cues reach fine_weights though |shown - state| is 0


def test_platt_scaling_is_fitted_to_the_outcomes_and_folded_into_the_graph_exactly(tiny_cfg, small_clip):
    from recsm.training.confidence import ClipCache, fit_logit_scaling

    torch.manual_seed(0)
    model = RecSM(tiny_cfg).eval()
    left, right, _ = stereo_batch(small_clip, 1)
    prev = stereo_batch(small_clip, 0)[2] + 1.5
    head = model.confidence_head
    with torch.no_grad():
        for parameter in head.parameters():
            parameter.copy_(torch.randn_like(parameter))
        result = model.step(left, right, prev)
        cues = cue_maps_of(result).repeat(32, 1, 1, 1)  # the same frame 32 times, each with its own draw of outcomes
        logit = head.full_resolution_logit(head.coarse_logit(cues))
    # Outcomes drawn from a known miscalibration of this logit: the fit must find it back.
    truth_scale, truth_offset = 0.5, -0.7
    generator = torch.Generator().manual_seed(1)
    outcomes = torch.rand(logit.shape, generator=generator) < torch.sigmoid(truth_scale * logit + truth_offset)
    cache = ClipCache(cues.half().float(), outcomes, torch.ones_like(outcomes))
    with torch.no_grad():
        logit = head.full_resolution_logit(head.coarse_logit(cache.cues))
    fit = fit_logit_scaling(model, cache)
    assert fit["loss_after"] < fit["loss_before"]
    assert abs(fit["scale"] - truth_scale) < 0.15 and abs(fit["offset"] - truth_offset) < 0.15, fit
    head.fold_logit_scaling(fit["scale"], fit["offset"])
    with torch.no_grad():
        folded = head.full_resolution(head.coarse_logit(cache.cues))
        after = model.step(left, right, prev)
    torch.testing.assert_close(folded, torch.sigmoid(fit["scale"] * logit + fit["offset"]), atol=1e-5, rtol=0)
    assert torch.equal(after.shown, result.shown) and torch.equal(after.state, result.state)


def cue_maps_of(result):
    from recsm.model.confidence import cue_maps

    return cue_maps(result.confidence_inputs)


def test_training_forward_returns_every_intermediate(tiny_cfg, small_clip):
    model = RecSM(tiny_cfg).train()
    left, right, disp = stereo_batch(small_clip)
    final, out = model(left, right, disp)
    assert [set(s.branches) for s in out.scs] == [{"small", "medium", "large"}] * 3
    assert all(s.dom.shape == (1, 1, 64, 128) for s in out.scs)
    assert final is out.scs[-1].dom


def test_bad_sizes_and_k_raise_value_errors(tiny_model):
    x = torch.rand(1, 3, 60, 128) * 255
    with pytest.raises(ValueError, match=r"60x128 is not a multiple of 16"):
        tiny_model(x, x, torch.zeros(1, 1, 60, 128))
    y = torch.rand(1, 3, 64, 128)
    with pytest.raises(ValueError, match="k must be between 1 and num_scs=3"):
        tiny_model(y, y, torch.zeros(1, 1, 64, 128), k=4)
    with pytest.raises(ValueError, match="prev_disp"):
        tiny_model(y, y, torch.zeros(1, 1, 32, 128))


def test_presets_are_data_and_unknown_preset_is_refused():
    assert RecSMConfig.preset("paper").backbone.stage_blocks == (3, 4, 6, 3)
    assert RecSMConfig.preset("paper").size_multiple == 32
    assert RecSMConfig.from_json(RecSMConfig.preset("lite").to_json()) == RecSMConfig.preset("lite")
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        RecSMConfig.preset("huge")


@pytest.mark.parametrize("state", ["coarse", "full"])
def test_a_coarse_state_forgets_context_detail_finer_than_the_dom_scale(tiny_cfg, small_clip, state):
    """Detail of the previous disparity below 1/4 (zero-mean inside every 4x4 block) cannot reach the
    output with the coarse state, so a recursion cannot accumulate it; the full state carries it."""
    torch.manual_seed(0)
    # The photometric term needs the coarse state (it scores whole disparities); it reads no context detail either.
    photometric = 32.0 if state == "coarse" else 0.0
    model = RecSM(dataclasses.replace(tiny_cfg, recursion_state=state, upsample_photometric=photometric)).eval()
    left, right, disp = stereo_batch(small_clip, 1)
    checker = torch.tensor([[1.0, -1.0], [-1.0, 1.0]]).repeat(32, 64).view(1, 1, 64, 128) * 0.5
    with torch.no_grad():
        plain, detailed = model.step(left, right, disp), model.step(left, right, disp + checker)
    gaps = [(plain.state - detailed.state).abs().max().item(), (plain.shown - detailed.shown).abs().max().item()]
    if state == "coarse":
        assert max(gaps) < 1e-4
    else:
        assert min(gaps) > 0.1


def test_an_unknown_recursion_state_is_refused():
    with pytest.raises(ValueError, match="recursion_state must be 'full' or 'coarse'"):
        RecSMConfig.preset("tiny", recursion_state="half")
