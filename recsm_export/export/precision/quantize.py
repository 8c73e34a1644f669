"""int8 step graphs: static QDQ quantization with ONNX Runtime's quantizer, calibrated on generated clips.

Only the learned feature, aggregation, attention and DOM convolutions are quantized (per-channel
int8 weights, uint8 activations). Every convolution that carries a disparity stays fp32: the
residual heads (`logits`, the DOM's `residual`), the convex upsampler's mask, and the fixed-weight
convolutions the exporter writes for pooling and for the CPU-layout rewrites. Quantizing those too
(every Conv, measured in session 8 at 384x1248) cost 0.6 D1 points on one generated frame and
3.5 px at p99; with them in fp32 the same frame's D1 did not move (docs/design.md).

Calibration feeds come from generated clips of their own seeds (never an evaluation, validation or
sample seed), with the previous frame's ground truth as the context, as a deployment's previous
output would be. A calibration that does not look like real input (constant images) gives ranges
that clip real activations; the accuracy gate (accuracy_gate.py) is what refuses such a graph.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx

from recsm.data.synthetic import generate_clip, is_held_out_seed

CALIBRATION_SEEDS = (610_001, 610_002, 610_003)  # generated clips used for nothing else
CALIBRATION_SOURCES = ("generated", "constant")  # "constant": flat grey images, a calibration that must fail the gate
# Convolutions that stay fp32, by the module path the exporter writes into node names.
KEPT_FP32 = ("/logits/", "/residual", "/upsampler/", "/LeakyRelu/")


@dataclass
class QuantizeResult:
    file: str
    quantized_convs: int
    fp32_convs: int
    calibration: str
    calibration_samples: int
    seconds: float


def quantizable_convs(model: onnx.ModelProto) -> list[str]:
    """Names of the Conv nodes that get int8: learned weights, and no disparity in their output."""
    learned = {i.name for i in model.graph.initializer if "Constant" not in i.name}
    return [n.name for n in model.graph.node
            if n.op_type == "Conv" and n.input[1] in learned and not any(part in n.name for part in KEPT_FP32)]


def _image(frame: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(frame.transpose(2, 0, 1)[None].astype(np.float32))


def calibration_feeds(height: int, width: int, source: str = "generated", frames: int = 3) -> list[dict[str, np.ndarray]]:
    """Step-graph inputs (left, right, prev_disp) to calibrate on."""
    if source not in CALIBRATION_SOURCES:
        raise ValueError(f"calibration source must be one of {', '.join(CALIBRATION_SOURCES)}, got {source!r}")
    if source == "constant":
        grey = np.full((1, 3, height, width), 128.0, np.float32)
        return [{"left": grey, "right": grey, "prev_disp": np.full((1, 1, height, width), 8.0, np.float32)}]
    assert not any(is_held_out_seed(s) for s in CALIBRATION_SEEDS)
    feeds = []
    for seed in CALIBRATION_SEEDS:
        clip = generate_clip(seed, height, width, frames)
        for t in range(1, frames):
            feeds.append({"left": _image(clip.left[t]), "right": _image(clip.right[t]),
                          "prev_disp": np.ascontiguousarray(clip.disparity[t - 1][None, None].astype(np.float32))})
    return feeds


def quantize_step_graph(fp32_path: Path, out_path: Path, feeds: list[dict[str, np.ndarray]], calibration: str = "generated") -> QuantizeResult:
    """Write the int8 QDQ version of the step graph at `fp32_path` to `out_path`."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.items = iter(feeds)

        def get_next(self):
            return next(self.items, None)

    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="recsm-quantize-") as scratch:
        prepared = Path(scratch) / "prepared.onnx"
        # Shape inference and constant folding first, as the quantizer asks; symbolic shapes are not needed (fixed sizes).
        quant_pre_process(str(fp32_path), str(prepared), skip_symbolic_shape=True)
        model = onnx.load(str(prepared))
        selected = quantizable_convs(model)
        convs = sum(n.op_type == "Conv" for n in model.graph.node)
        written = Path(scratch) / "int8.onnx"
        quantize_static(str(prepared), str(written), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, nodes_to_quantize=selected)
        quantized = onnx.load(str(written))
        onnx.checker.check_model(quantized)
        _copy_metadata(onnx.load(str(fp32_path), load_external_data=False), quantized, "int8 QDQ (learned convolutions)")
        onnx.save(quantized, str(out_path))
    return QuantizeResult(out_path.name, len(selected), convs - len(selected), calibration, len(feeds),
                          time.perf_counter() - started)


def _copy_metadata(source: onnx.ModelProto, target: onnx.ModelProto, precision: str) -> None:
    del target.metadata_props[:]
    for prop in source.metadata_props:
        target.metadata_props.add(key=prop.key, value=prop.value)
    target.metadata_props.add(key="recsm.precision", value=precision)
