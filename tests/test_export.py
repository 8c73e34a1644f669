import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from recsm import RecSM, RecSMConfig
from recsm.model.checkpoint import save_checkpoint
from recsm_export import runtime
from recsm_export.errors import ExportError
from recsm_export.export import bundle as bundle_io
from recsm_export.export import pipeline
from recsm_export.export.pipeline import export_bundle
from recsm_export.export.simplify import simplify_graph
from recsm_export.export.torch_to_onnx import read_opset
from recsm_export.export.validate import ValidationError

from .conftest import tiny_options


@pytest.mark.slow
def test_every_k_and_the_keyframe_graph_export_at_opset_17_and_validate(tiny_bundle):
    manifest = bundle_io.load(tiny_bundle.bundle)
    assert set(manifest.graphs) == {"recsm_k1", "recsm_k2", "recsm_k3", "init"}
    for graph in manifest.graphs.values():
        proto = onnx.load(str(tiny_bundle.bundle / graph.file))
        assert read_opset(proto) == 17
        meta = {p.key: p.value for p in proto.metadata_props}
        assert meta["recsm.preset"] == "tiny" and "UNTRAINED" in meta["recsm.weights"]
        assert graph.nodes_after <= graph.nodes_before
        # The tiny DOM's residual blocks end in LeakyRelu after an Add: rewritten for the blocked layout.
        assert graph.cpu_layout["error"] is None and graph.cpu_layout["leaky_relus_rewritten"] > 0
        producer = {output: n.op_type for n in proto.graph.node for output in n.output}
        assert not [n for n in proto.graph.node if n.op_type == "LeakyRelu" and producer.get(n.input[0]) == "Add"]
    step_validations = [v for v in tiny_bundle.validations if v.file != "init.onnx"]
    assert all(len(v.closed_loop) == 3 and len(v.open_loop) == 3 for v in step_validations)
    assert all(v.passed for v in tiny_bundle.validations)
    assert manifest.model["trained"] is False and "UNTRAINED" in manifest.model["weights"]
    assert manifest.model["residual_ranges"] == [[4, 8, 16], [2, 4, 8], [1, 2, 4]]
    for carried, module in bundle_io.RUNTIME_FILES.items():  # the runtime's modules, verbatim
        assert (tiny_bundle.bundle / carried).read_text() == Path(module.__file__).read_text()
    assert set(bundle_io.RUNTIME_FILES) >= {"runner.py", "recsm_manifest.py", "recsm_providers.py", "recsm_depth.py",
                                            "recsm_graph_sessions.py", "recsm_keyframe_policy.py", "recsm_frame_geometry.py"}


def test_the_profile_times_every_graph_on_the_cpu_provider(tiny_bundle):
    providers = {p.name: p for p in tiny_bundle.profile.providers}
    assert providers["CPUExecutionProvider"].available
    files = {(g.file, g.provider) for g in tiny_bundle.profile.graphs}
    assert ("recsm_k3.onnx", "CPUExecutionProvider") in files
    row = tiny_bundle.profile.graphs[0]
    assert row.onnxruntime.min_ms <= row.onnxruntime.median_ms <= row.onnxruntime.max_ms and row.torch_over_onnxruntime > 0


def test_an_absent_provider_is_listed_with_its_reason_and_never_timed(tiny_bundle):
    providers = {p.name: p for p in tiny_bundle.profile.providers}
    cuda = providers["CUDAExecutionProvider"]
    if cuda.available:
        pytest.skip("CUDA is usable here: no absent provider to check")
    assert "not offered" in cuda.reason
    assert not any(g.provider == "CUDAExecutionProvider" for g in tiny_bundle.profile.graphs)


@pytest.mark.slow
def test_dynamic_graphs_validate_at_two_sizes(tmp_path):
    report = export_bundle(tiny_options(tmp_path / "dyn", k=[2], dynamic=True, frames=2), log=lambda m: None)
    sizes = {(v.height, v.width) for v in report.validations}
    assert sizes == {(64, 128), (48, 144)}
    assert report.manifest.graphs["recsm_k2"].inputs[0].shape == [1, 3, "height", "width"]
    assert report.manifest.graphs["recsm_k2"].cpu_layout["convs_padded"] == 0  # zero channels need a static size


@pytest.mark.slow
def test_perturbed_initializer_fails_validation_and_leaves_existing_bundle(tmp_path, monkeypatch):
    out = tmp_path / "bundle"
    out.mkdir()
    (out / "manifest.json").write_text("{}")  # an earlier bundle: an export may replace it, but only when it succeeds
    (out / "keep.txt").write_text("an older bundle")

    def perturbing_simplify(path):
        result = simplify_graph(path)
        if path.name == "init.onnx":
            # Untrained step graphs start near the identity, so perturb the keyframe graph's
            # cost-volume logits, which its output depends on directly.
            proto = onnx.load(str(path))
            tensor = next(t for t in proto.graph.initializer if t.name == "model.keyframe_head.logits.bias")
            values = onnx.numpy_helper.to_array(tensor).copy()
            values[0] += 3.0  # favour one disparity candidate (a shift of all would cancel in the softmax)
            tensor.CopyFrom(onnx.numpy_helper.from_array(values, tensor.name))
            onnx.save(proto, str(path))
        return result

    monkeypatch.setattr(pipeline, "simplify_graph", perturbing_simplify)
    with pytest.raises(ValidationError, match=r"init.onnx at 64x128 on CPUExecutionProvider \(fp32\): open loop frame 0: max abs error .* px \(limit 0.05\)"):
        export_bundle(tiny_options(out, k=[1], frames=2), log=lambda m: None)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt", "manifest.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["bundle"]  # no partial directory left behind


@pytest.mark.slow
def test_opset_other_than_requested_is_an_error(tmp_path, monkeypatch):
    import torch

    real_export = torch.onnx.export

    def exporter_that_upgrades(*args, **kwargs):
        kwargs["opset_version"] = kwargs["opset_version"] + 1
        return real_export(*args, **kwargs)

    monkeypatch.setattr(torch.onnx, "export", exporter_that_upgrades)
    with pytest.raises(ExportError, match="asked for opset 17, the exporter wrote opset 18"):
        export_bundle(tiny_options(tmp_path / "b", k=[1]), log=lambda m: None)
    assert not (tmp_path / "b").exists()


def test_k_beyond_the_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="this checkpoint has 3 SCS blocks, so K must be 1..3"):
        export_bundle(tiny_options(tmp_path / "b", k=[4]), log=lambda m: None)


@pytest.fixture()
def bundle_copy(tiny_bundle, tmp_path):
    target = tmp_path / "copy"
    shutil.copytree(tiny_bundle.bundle, target)
    return target


def test_missing_file_is_refused(bundle_copy):
    (bundle_copy / "recsm_k2.onnx").unlink()
    with pytest.raises(runtime.BundleMissingFileError, match="recsm_k2.onnx is listed in the manifest but missing"):
        bundle_io.load(bundle_copy)


def test_altered_byte_is_refused(bundle_copy):
    path = bundle_copy / "init.onnx"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(runtime.BundleChecksumError, match="init.onnx does not match its sha256"):
        bundle_io.load(bundle_copy)


def test_unknown_schema_version_is_refused(bundle_copy):
    manifest = json.loads((bundle_copy / "manifest.json").read_text())
    manifest["schema_version"] = 99
    (bundle_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(runtime.BundleSchemaError, match="schema version 99 is not supported"):
        bundle_io.load(bundle_copy)


@pytest.mark.parametrize("name", ["../outside.onnx", "/etc/passwd", "sub/../../x"])
def test_file_names_escaping_the_bundle_are_refused(bundle_copy, name):
    manifest = json.loads((bundle_copy / "manifest.json").read_text())
    manifest["files"][name] = {"sha256": "0" * 64, "bytes": 1}
    (bundle_copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(runtime.BundleUnsafePathError, match="outside the bundle"):
        bundle_io.load(bundle_copy)


def test_symlink_escaping_the_bundle_is_refused(bundle_copy, tmp_path):
    outside = tmp_path / "elsewhere.onnx"
    shutil.copyfile(bundle_copy / "init.onnx", outside)
    (bundle_copy / "init.onnx").unlink()
    (bundle_copy / "init.onnx").symlink_to(outside)
    with pytest.raises(runtime.BundleUnsafePathError, match="resolves outside the bundle"):
        bundle_io.load(bundle_copy)


def test_closed_loop_tolerates_a_few_amplified_pixels_but_not_a_drifting_region_or_a_systematic_error():
    from recsm_export.export.validate import OutputComparison

    bounds = dict(atol=0.05, tail_limit=0.5, max_limit=2.0)  # the closed-loop factors: 10x and 40x atol
    torch_out = np.zeros((1, 1, 100, 100), np.float32)
    few = torch_out.copy()
    few[0, 0, 3, 7:12] = 0.6  # 5 of 10,000 pixels where the recursion amplified rounding past the tail bound
    assert not OutputComparison.of(few, torch_out, atol=0.05).passed  # open loop: every pixel within atol
    assert OutputComparison.of(few, torch_out, **bounds).passed
    region = torch_out.copy()
    region[0, 0, 3, 7:27] = 0.6  # 20 pixels (0.2 %): the 99.9th percentile shows it
    assert not OutputComparison.of(region, torch_out, **bounds).passed
    runaway = few.copy()
    runaway[0, 0, 50, 50] = 3.0
    assert not OutputComparison.of(runaway, torch_out, **bounds).passed
    broken = few.copy()
    broken[0, 0, 60, 60] = np.nan
    assert not OutputComparison.of(broken, torch_out, **bounds).passed
    systematic = torch_out + 0.06  # every pixel a little off: the p99 shows it
    assert not OutputComparison.of(systematic, torch_out, **bounds).passed
    # Where the model itself diverges that far from a perturbation of the export's size, so may the export.
    chaotic = OutputComparison.of(region, torch_out, atol=0.05)
    assert OutputComparison.of(region, torch_out, **bounds, reference=chaotic).passed
    calm = OutputComparison.of(torch_out, torch_out, atol=0.05)
    assert not OutputComparison.of(region, torch_out, **bounds, reference=calm).passed

@pytest.mark.slow
def test_an_error_that_compounds_through_the_recursion_fails_the_closed_loop(tiny_bundle, monkeypatch):
    from recsm_export.export import validate
    from recsm_export.export.graphs import step_spec

    model, _ = pipeline.load_model(tiny_options(tiny_bundle.bundle))
    exact = validate.create_session

    class Biased:  # 0.03 px too far on every step: within atol open loop, growing when fed back
        def __init__(self, path, settings):
            self.session = exact(path, settings)

        def get_outputs(self):
            return self.session.get_outputs()

        def run(self, names, feeds):
            return [out + 0.03 for out in self.session.run(names, feeds)]

    monkeypatch.setattr(validate, "create_session", Biased)
    result = validate.validate_graph(model, step_spec(1), tiny_bundle.bundle / "recsm_k1.onnx", validate.validation_clip(64, 128, 5), 0.05)
    assert result.open_loop and all(c.passed for c in result.open_loop)
    assert not result.passed and "closed loop frame 1" in result.first_failure()


@pytest.mark.slow
def test_a_wrong_state_output_fails_validation_and_is_named(tmp_path, monkeypatch):
    """A graph whose shown disparity is right but whose state output is off fails open loop, named as the state."""
    from recsm_export.export import validate
    from recsm_export.export.graphs import step_spec

    torch.manual_seed(0)
    model = RecSM(dataclasses.replace(RecSMConfig.preset("tiny"), upsample_photometric=32.0)).eval()
    checkpoint = save_checkpoint(model, tmp_path / "shown.safetensors")
    report = export_bundle(tiny_options(tmp_path / "bundle", k=[1], frames=2, random_init=False, checkpoint=checkpoint),
                           log=lambda m: None)
    exact = validate.create_session

    class StateOff:  # disp exact, state 0.2 px too far
        def __init__(self, path, settings):
            self.session = exact(path, settings)

        def get_outputs(self):
            return self.session.get_outputs()

        def run(self, names, feeds):
            shown, state, confidence = self.session.run(names, feeds)
            return [shown, state + 0.2, confidence]

    monkeypatch.setattr(validate, "create_session", StateOff)
    result = validate.validate_graph(model, step_spec(1), report.bundle / "recsm_k1.onnx", validate.validation_clip(64, 128, 3), 0.05)
    assert all(c.passed for c in result.open_loop) and not any(c.passed for c in result.open_loop_state)
    assert "open loop (state output) frame 0" in result.first_failure()


def test_identical_constants_are_merged_and_the_graph_computes_the_same(tmp_path):
    from onnx import TensorProto, helper, numpy_helper

    from recsm_export.export.cpu_layout import merge_duplicate_initializers

    values = np.arange(6, dtype=np.float32).reshape(2, 3)
    inits = [numpy_helper.from_array(values, "a"), numpy_helper.from_array(values.copy(), "b"),
             numpy_helper.from_array(values + 1, "c"), numpy_helper.from_array(values.copy(), "shown")]
    nodes = [helper.make_node("Add", ["x", "a"], ["y"]), helper.make_node("Mul", ["y", "b"], ["z"]),
             helper.make_node("Sub", ["z", "c"], ["out"]), helper.make_node("Identity", ["a"], ["copy"])]
    tensor = lambda name: helper.make_tensor_value_info(name, TensorProto.FLOAT, [2, 3])  # noqa: E731
    graph = helper.make_graph(nodes, "g", [tensor("x")], [tensor("out"), tensor("copy"), tensor("shown")], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    import onnxruntime as ort

    x = {"x": np.full((2, 3), 0.5, np.float32)}
    before = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, x)
    # "b" is "a" again; "c" differs; "shown" is a graph output, which a caller sees: kept.
    assert merge_duplicate_initializers(model) == 1
    assert sorted(i.name for i in model.graph.initializer) == ["a", "c", "shown"]
    onnx.checker.check_model(model)
    after = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, x)
    for old, new in zip(before, after):
        np.testing.assert_array_equal(old, new)
