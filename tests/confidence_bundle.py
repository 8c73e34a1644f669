"""Schema-3 bundles made in a second from the committed small bundle (tests/data/small-bundle, schema 2): each graph
gets a `confidence` output computed from its disparity, so the confidence paths of recsm-run run without an export.
`pool` halves the confidence's size: a bundle whose confidence is not the frame's size, declared as it is."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import onnx
from onnx import TensorProto, helper

SMALL_BUNDLE = Path(__file__).parent / "data" / "small-bundle"


def _with_confidence(path: Path, scale: float, pool: bool) -> list:
    model = onnx.load(path)
    graph = model.graph
    factor = helper.make_tensor("confidence_scale", TensorProto.FLOAT, [], [scale])
    graph.initializer.append(factor)
    nodes = [helper.make_node("Mul", ["disp", "confidence_scale"], ["confidence_logit"]),
             helper.make_node("Sigmoid", ["confidence_logit"], ["confidence_full" if pool else "confidence"])]
    if pool:
        nodes.append(helper.make_node("AveragePool", ["confidence_full"], ["confidence"], kernel_shape=[2, 2], strides=[2, 2]))
    graph.node.extend(nodes)
    height, width = (32, 64) if pool else (64, 128)
    graph.output.append(helper.make_tensor_value_info("confidence", TensorProto.FLOAT, [1, 1, height, width]))
    onnx.save(model, path)
    return [1, 1, height, width]


def confidence_bundle(out: Path, scale: float = 0.05, pool: bool = False) -> Path:
    """A copy of the small bundle whose graphs also output confidence = sigmoid(scale * disp)."""
    shutil.copytree(SMALL_BUNDLE, out)
    manifest = json.loads((out / "manifest.json").read_text())
    for graph in manifest["graphs"].values():
        shape = _with_confidence(out / graph["file"], scale, pool)
        graph["outputs"].append({"name": "confidence", "shape": shape, "dtype": "float32", "meaning": "P(within KITTI's rule)"})
        data = (out / graph["file"]).read_bytes()
        manifest["files"][graph["file"]] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    manifest["schema_version"] = 3
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return out
