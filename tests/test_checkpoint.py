import dataclasses

import pytest
import torch
from safetensors.torch import save_file

from recsm import CheckpointError, RecSM, RecSMConfig, load_checkpoint, save_checkpoint
from recsm.model.checkpoint import load_matching_weights


@pytest.mark.slow
def test_round_trip_gives_identical_outputs(tiny_model, tmp_path):
    path = save_checkpoint(tiny_model, tmp_path / "m.safetensors")
    loaded = load_checkpoint(path)
    assert loaded.cfg == tiny_model.cfg
    x = torch.rand(1, 3, 64, 128) * 255
    d = torch.full((1, 1, 64, 128), 3.0)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x, x, d), tiny_model(x, x, d), rtol=0, atol=0)


def test_config_mismatch_names_the_field(tiny_model, tmp_path):
    path = save_checkpoint(tiny_model, tmp_path / "m.safetensors")
    with pytest.raises(CheckpointError, match=r"config mismatch at 'num_scs': expected 2, checkpoint has 3"):
        load_checkpoint(path, config=RecSMConfig.preset("tiny", num_scs=2))
    other_backbone = dataclasses.replace(tiny_model.cfg.backbone, fpn_channels=12)
    with pytest.raises(CheckpointError, match=r"'backbone.fpn_channels': expected 12, checkpoint has 8"):
        load_checkpoint(path, config=RecSMConfig.preset("tiny", backbone=other_backbone))


def test_shape_mismatch_names_the_first_tensor(tiny_model, tmp_path):
    state = {n: t.contiguous() for n, t in tiny_model.state_dict().items()}
    first = next(iter(state))
    state[first] = torch.zeros(7, 7)
    path = tmp_path / "bad.safetensors"
    save_file(state, str(path), metadata={"format": "recsm-weights/1", "recsm_config": tiny_model.cfg.to_json()})
    with pytest.raises(CheckpointError, match=rf"tensor '{first}' has shape \(7, 7\)"):
        load_checkpoint(path)


def test_truncated_and_foreign_files_are_refused(tiny_model, tmp_path):
    path = save_checkpoint(tiny_model, tmp_path / "m.safetensors")
    data = path.read_bytes()
    truncated = tmp_path / "cut.safetensors"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="cut.safetensors"):
        load_checkpoint(truncated)
    pickle_like = tmp_path / "model.pt"
    pickle_like.write_bytes(b"\x80\x04\x95 not a safetensors file")
    with pytest.raises(CheckpointError, match="not a readable safetensors checkpoint"):
        load_checkpoint(pickle_like)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "absent.safetensors")


def test_fine_tuning_into_a_grown_model_loads_what_fits_and_names_the_rest(tmp_path):
    torch.manual_seed(0)
    bilinear = RecSM(RecSMConfig.preset("tiny", dom_upsample="bilinear", upsample_guidance=0.0))
    path = save_checkpoint(bilinear, tmp_path / "m.safetensors")
    grown = RecSM(RecSMConfig.preset("tiny"))  # the same network plus the DOM's convex upsampler
    fresh = load_matching_weights(grown, path)
    assert fresh == ["dom.upsampler.mask.bias", "dom.upsampler.mask.weight"]
    torch.testing.assert_close(grown.dom.head[0].weight, bilinear.dom.head[0].weight, rtol=0, atol=0)
    # A checkpoint tensor that does not fit is refused by name, and nothing is half-loaded.
    before = {k: v.clone() for k, v in grown.state_dict().items()}
    wider = RecSM(RecSMConfig.preset("tiny", dom_channels=6))
    with pytest.raises(CheckpointError, match=r"'dom\.[a-z0-9._]+' has shape \(6, .*model expects \(4, "):
        load_matching_weights(grown, save_checkpoint(wider, tmp_path / "wider.safetensors"))
    assert all(torch.equal(before[k], v) for k, v in grown.state_dict().items())


def test_fine_tuning_into_a_partly_replaced_model_reinitialises_only_the_named_modules(tmp_path):
    torch.manual_seed(0)
    uniform = RecSM(RecSMConfig.preset("tiny", aggregation_channels=(8,)))
    path = save_checkpoint(uniform, tmp_path / "m.safetensors")
    narrow = RecSM(RecSMConfig.preset("tiny", aggregation_channels=(8, 4)))  # SCS 2 and 3 half as wide
    # Without naming them, the narrower SCS 2 is refused by its first tensor.
    with pytest.raises(CheckpointError, match=r"'mrems\.1\.[a-z0-9.]+' has shape"):
        load_matching_weights(narrow, path)
    fresh_weight = narrow.mrems[1].branches["large"].logits.weight.clone()
    fresh = load_matching_weights(narrow, path, reinitialise=("mrems.1", "mrems.2"))
    assert fresh and all(name.startswith(("mrems.1.", "mrems.2.")) for name in fresh)
    assert torch.equal(narrow.mrems[1].branches["large"].logits.weight, fresh_weight)
    uniform_state = uniform.state_dict()
    for name, tensor in narrow.state_dict().items():
        if name not in fresh:
            assert torch.equal(tensor, uniform_state[name]), name
    with pytest.raises(CheckpointError, match="no module of that name"):
        load_matching_weights(narrow, path, reinitialise=("mrem.1",))


def test_configs_stored_with_one_aggregation_width_still_load():
    stored = RecSMConfig.preset("tiny").to_dict()
    stored["aggregation_channels"] = 8  # how checkpoints wrote it before widths were per SCS
    cfg = RecSMConfig.from_dict(stored)
    assert cfg.aggregation_channels == (8,) and [cfg.aggregation_width(i) for i in range(3)] == [8, 8, 8]
    assert [RecSMConfig.preset("lite").aggregation_width(i) for i in range(3)] == [32, 16, 16]
    with pytest.raises(ValueError, match="aggregation_channels must be positive ints"):
        RecSMConfig.preset("tiny", aggregation_channels=(8, 0))
