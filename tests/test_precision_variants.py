"""Precision variants: built, validated, gated against ground truth, listed or refused with their figures,
and picked by the runner."""

import dataclasses
import json

import numpy as np
import onnx
import pytest

from recsm import RecSM, load_checkpoint, save_checkpoint
from recsm.model.checkpoint import SHIPPED_CHECKPOINT
from recsm_export.export.pipeline import export_bundle
from recsm_export.export.precision import table as precisions
from recsm_export.runtime.runner import StreamRunner, load_manifest

from .conftest import tiny_options
from .test_providers import OPENVINO, needs_openvino

CPU = "CPUExecutionProvider"


def test_the_precision_table_names_files_and_hints():
    assert precisions.names() == ["fp32", "bf16", "int8", "fp16"]
    assert precisions.spec("int8").file_for("recsm_k3.onnx") == "recsm_k3.int8.onnx"
    assert precisions.spec("bf16").file_for("recsm_k3.onnx") == "recsm_k3.onnx"  # bf16 is a hint on the fp32 graphs
    assert precisions.spec("fp16").hint_on("TensorrtExecutionProvider") == "fp16"
    assert precisions.spec("fp16").hint_on(CPU) == "fp32"
    with pytest.raises(ValueError, match="unknown precision 'int4'.*fp32, bf16, int8, fp16"):
        precisions.spec("int4")


def test_an_unknown_precision_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match="unknown precision 'fp8'"):
        export_bundle(tiny_options(tmp_path / "b", k=[1], precisions=["fp32", "fp8"]), log=lambda m: None)
    assert not (tmp_path / "b").exists()


@pytest.fixture(scope="module")
def badly_calibrated(tmp_path_factory):
    """The shipped weights at a small size, int8 calibrated on constant grey images: ranges that clip
    every real activation. Without the photometric term on the shown output: at 64x128 it repairs most of
    such a step's error in what is shown (+0.03 D1 points, where without it the gate sees +0.75)."""
    folder = tmp_path_factory.mktemp("variants")
    shipped = load_checkpoint(SHIPPED_CHECKPOINT)
    plain = RecSM(dataclasses.replace(shipped.cfg, upsample_photometric=0.0))
    plain.load_state_dict(shipped.state_dict())
    checkpoint = save_checkpoint(plain, folder / "without-term.safetensors")
    out = folder / "bundle"
    logs = []
    report = export_bundle(tiny_options(out, k=[1], random_init=False, checkpoint=checkpoint, preset="lite",
                                        precisions=["fp32", "int8", "fp16"], int8_calibration="constant", gate_frames=3,
                                        providers=["cpu"]), log=logs.append)
    return report, logs


@pytest.mark.slow
def test_an_int8_variant_that_fails_the_accuracy_gate_leaves_no_trace_and_the_others_stay(badly_calibrated):
    report, logs = badly_calibrated
    rows = {row["precision"]: row for row in report.manifest.variants["candidates"] if row["provider"] == CPU}
    refused = rows["int8"]
    assert not refused["accepted"]
    # Refused by the gate, with the figures: its D1 and fp32's on the same frames.
    assert "accuracy gate" in refused["refused_because"] and "against fp32's" in refused["refused_because"]
    int8_d1 = refused["accuracy"]["recsm_k1.int8.onnx"]["synthetic_d1_percent"]
    fp32_d1 = rows["fp32"]["accuracy"]["recsm_k1.onnx"]["synthetic_d1_percent"]
    assert int8_d1 > fp32_d1 + 0.3
    assert any("stays out of the bundle's sessions" in m for m in logs)
    # No int8 file in the bundle or its manifest; fp32 and fp16 intact, verified and usable.
    assert not (report.bundle / "recsm_k1.int8.onnx").exists()
    manifest = load_manifest(report.bundle)
    assert not any("int8" in name for name in manifest.files)
    listed = {(e.provider, e.precision) for e in manifest.sessions}
    assert (CPU, "fp32") in listed and (CPU, "fp16") in listed and (CPU, "int8") not in listed
    frame = np.full((64, 128, 3), 100, np.uint8)
    assert StreamRunner.open(report.bundle, precision="fp32").step(frame, frame).shape == (64, 128)


def test_the_runner_runs_the_variant_a_user_names_and_refuses_one_the_bundle_lacks(badly_calibrated):
    report, _ = badly_calibrated
    runner = StreamRunner.open(report.bundle, precision="fp16")
    assert (runner.stats.provider, runner.stats.precision) == (CPU, "fp16")
    assert (runner.sessions.step_file, runner.sessions.keyframe_file) == ("recsm_k1.fp16.onnx", "init.onnx")
    frame = np.random.default_rng(0).integers(0, 255, (64, 128, 3), np.uint8)
    fp16 = runner.step(frame, frame)
    fp32 = StreamRunner.open(report.bundle, precision="fp32").step(frame, frame)
    assert np.abs(fp16 - fp32).max() < 0.5  # fp16 carries a disparity to a few hundredths of a pixel
    with pytest.raises(ValueError, match="no validated 'int8' session.*fp16, fp32"):
        StreamRunner.open(report.bundle, precision="int8")


@pytest.mark.slow
def test_reduced_precision_graphs_keep_the_disparity_path_in_fp32(tiny_bundle, tmp_path):
    from recsm_export.export.precision.quantize import calibration_feeds, quantizable_convs, quantize_step_graph

    graph = tiny_bundle.bundle / "recsm_k1.onnx"
    selected = quantizable_convs(onnx.load(str(graph)))
    assert any("/features/" in name for name in selected) and any("/aggregate/" in name for name in selected)
    assert not any(part in name for name in selected for part in ("/logits/", "/residual", "/upsampler/"))
    result = quantize_step_graph(graph, tmp_path / "int8.onnx", calibration_feeds(64, 128, frames=2))
    quantized = onnx.load(str(tmp_path / "int8.onnx"))
    assert result.quantized_convs == len(selected) > 0
    assert any(n.op_type == "QuantizeLinear" for n in quantized.graph.node)
    # The residual heads take fp32 weights: no DequantizeLinear feeds their weight input.
    dequantized = {n.output[0] for n in quantized.graph.node if n.op_type == "DequantizeLinear"}
    heads = [n for n in quantized.graph.node if n.op_type == "Conv" and "/logits/" in n.name]
    assert heads and not any(n.input[1] in dequantized for n in heads)


@needs_openvino
def test_bf16_on_openvino_is_gated_and_listed_with_its_figures(tmp_path):
    report = export_bundle(tiny_options(tmp_path / "b", k=[1], providers=["cpu", "openvino"], precisions=["fp32", "bf16"],
                                        gate_frames=3), log=lambda m: None)
    rows = {(r["provider"], r["precision"]): r for r in report.manifest.variants["candidates"]}
    assert set(rows) == {(CPU, "fp32"), (OPENVINO, "fp32"), (OPENVINO, "bf16")}
    bf16 = rows[(OPENVINO, "bf16")]
    from recsm_export.runtime.openvino_backend import precision_unavailable_reason

    if precision_unavailable_reason("bf16"):  # an AVX2 CPU: refused with the reason, never listed as a copy of fp32
        assert not bf16["accepted"] and "no bf16 arithmetic" in bf16["refused_because"]
        assert (OPENVINO, "bf16") not in {(e.provider, e.precision) for e in report.manifest.sessions}
        return
    assert bf16["hint"] == "bf16" and bf16["accuracy"]["recsm_k1.onnx"]["synthetic_d1_percent"] is not None
    listed = {(e.provider, e.precision) for e in report.manifest.sessions}
    assert ((OPENVINO, "bf16") in listed) == bf16["accepted"]
    validation = json.loads((report.bundle / "validation.json").read_text())["graphs"]
    assert any(v["provider"] == OPENVINO and v["precision"] == "bf16" for v in validation)


def test_the_gate_refuses_a_rise_past_the_margin_on_either_set_and_names_the_figures():
    from recsm_export.export.precision.accuracy_gate import AccuracyFigures, verdict

    fp32 = AccuracyFigures(synthetic_d1=0.0500, aloe_d1=0.2400)
    assert verdict(AccuracyFigures(0.0529, 0.2420), fp32) == ""  # +0.29 and +0.2 points
    assert verdict(AccuracyFigures(0.0400, 0.2000), fp32) == ""  # better is fine
    refusal = verdict(AccuracyFigures(0.0500, 0.2440), fp32)
    assert refusal.startswith("Aloe closed-loop D1 24.40 % against fp32's 24.00 % (+0.40 points, limit +0.3)")
    assert "synthetic" in verdict(AccuracyFigures(float("nan"), 0.24), fp32)  # a NaN output never passes
    assert verdict(AccuracyFigures(0.0510, None), AccuracyFigures(0.0500, None)) == ""  # without Aloe: synthetic only
