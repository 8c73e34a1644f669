import dataclasses
import math

import pytest
import torch

from recsm import RecSM, RecSMConfig, save_checkpoint
from recsm.correlation import row_correlation
from recsm.reseed import GATE_BIAS
from recsm_export.pipeline import export_bundle

from .conftest import stereo_batch, tiny_options


def reseeding(cfg: RecSMConfig, **overrides) -> RecSM:
    torch.manual_seed(0)
    return RecSM(dataclasses.replace(cfg, reseed=True, **overrides)).eval()


def set_gate(model: RecSM, bias: float) -> None:
    with torch.no_grad():
        model.mrems[0].reseed.gate.weight.zero_()
        model.mrems[0].reseed.gate.bias.fill_(bias)


def test_weights_without_the_gate_load_and_the_gate_starts_nearly_closed(tiny_cfg, small_clip):
    torch.manual_seed(0)
    plain = RecSM(tiny_cfg).eval()
    model = reseeding(tiny_cfg)
    missing, unexpected = model.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(name.startswith("mrems.0.reseed.") for name in missing)
    assert all(m.reseed is None for m in model.mrems[1:])  # SCS 1 only
    left, right, disp = stereo_batch(small_clip)
    with torch.no_grad():
        small = model.features(torch.cat([left, right]))["small"]
        volume = row_correlation(small[:1], small[1:], model.correlation_bands["small"])
        estimate, candidate = torch.full_like(small[:1, :1], 1.0), torch.full_like(small[:1, :1], 5.0)
        moved = model.mrems[0].reseed(volume, estimate, candidate)
    share = moved / (candidate - estimate)
    opening = 1 / (1 + math.exp(-GATE_BIAS))
    assert share.min() > 0 and share.max() < 1.5 * opening  # a small, nonzero move towards the head's estimate


def test_an_open_gate_takes_the_heads_estimate_whatever_the_state(tiny_cfg, small_clip):
    # Without temporal attention (which reads the state itself) an open gate leaves nothing of a flat state's value.
    model = reseeding(tiny_cfg, attention_channels=0)
    left, right, disp = stereo_batch(small_clip)
    near, far = torch.full_like(disp, 3.0), torch.full_like(disp, 40.0)
    with torch.no_grad():
        set_gate(model, 50.0)
        open_near, open_far = model.step(left, right, near).state, model.step(left, right, far).state
        set_gate(model, -50.0)
        closed_near, closed_far = model.step(left, right, near).state, model.step(left, right, far).state
    torch.testing.assert_close(open_near, open_far, rtol=0, atol=1e-3)
    assert (closed_near - closed_far).abs().mean() > 1.0  # closed, each state is refined where it is


def test_the_gate_needs_the_heads_estimate(tiny_cfg, small_clip):
    model = reseeding(tiny_cfg)
    left, right, disp = stereo_batch(small_clip)
    both = model.features(torch.cat([left, right]))
    with pytest.raises(ValueError, match="reseed gate needs the head's candidate"):
        model.mrems[0]({n: f[:1] for n, f in both.items()}, {}, disp)


def test_a_reseeding_model_exports_and_validates(tmp_path, tiny_cfg):
    model = reseeding(tiny_cfg)
    set_gate(model, 0.0)  # half open: the gate's path carries weight in every graph
    checkpoint = save_checkpoint(model, tmp_path / "reseed.safetensors")
    report = export_bundle(tiny_options(tmp_path / "bundle", k=[1, 3], frames=3, random_init=False, checkpoint=checkpoint),
                           log=lambda m: None)
    assert report.validations and all(v.passed for v in report.validations)
