import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from recsm_export.export.cpu_layout import align_for_blocked_layout


def _graph(path, height=6, width=10):
    """x [1,16,H,W], c [1,5,H,W] -> LeakyRelu(x + conv(x)), and two convs of concat(x, c) sharing one weight:
    one Concat is also a graph output (must stay as it is), the other feeds only its conv."""
    rng = np.random.default_rng(0)
    inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 16, height, width]),
              helper.make_tensor_value_info("c", TensorProto.FLOAT, [1, 5, height, width])]
    outputs = [helper.make_tensor_value_info(name, TensorProto.FLOAT, None) for name in ("leaky", "a", "b", "cat")]
    weights = [numpy_helper.from_array(rng.standard_normal((16, 16, 3, 3)).astype(np.float32), "w_res"),
               numpy_helper.from_array(rng.standard_normal((16, 21, 3, 3)).astype(np.float32), "w_cat")]
    nodes = [
        helper.make_node("Conv", ["x", "w_res"], ["body"], pads=[1, 1, 1, 1]),
        helper.make_node("Add", ["x", "body"], ["sum"]),
        helper.make_node("LeakyRelu", ["sum"], ["leaky"], alpha=0.2),
        helper.make_node("Concat", ["x", "c"], ["cat"], axis=1),
        helper.make_node("Conv", ["cat", "w_cat"], ["a"], pads=[1, 1, 1, 1]),
        helper.make_node("Concat", ["c", "x"], ["cat_b"], axis=1),
        helper.make_node("Conv", ["cat_b", "w_cat"], ["b"], pads=[1, 1, 1, 1]),
    ]
    model = helper.make_model(helper.make_graph(nodes, "g", inputs, outputs, weights), opset_imports=[helper.make_opsetid("", 17)])
    onnx.save(model, str(path))
    return {"x": rng.standard_normal((1, 16, height, width)).astype(np.float32),
            "c": rng.standard_normal((1, 5, height, width)).astype(np.float32)}


def _run(path, feeds):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, feeds)


def test_rewrites_leave_every_output_unchanged(tmp_path):
    path = tmp_path / "g.onnx"
    feeds = _graph(path)
    before = _run(path, feeds)
    result = align_for_blocked_layout(path)
    assert (result.leaky_relus_rewritten, result.convs_padded, result.error) == (1, 2, None)
    after = _run(path, feeds)
    for old, new in zip(before, after):
        assert old.shape == new.shape
        np.testing.assert_allclose(new, old, rtol=1e-5, atol=1e-5)
    graph = onnx.load(str(path)).graph
    assert "LeakyRelu" not in {n.op_type for n in graph.node}
    # Both convs share one weight, so their padded copies are identical: merged into one, as are their zero channels.
    widths = sorted(onnx.numpy_helper.to_array(t).shape[1] for t in graph.initializer if t.name.endswith("aligned_weights"))
    assert widths == [32] and result.constants_merged == 2
    assert sum(t.name.endswith("zero_channels") for t in graph.initializer) == 1
    assert "w_cat" not in {t.name for t in graph.initializer}  # the unpadded weights are no longer used


def test_symbolic_spatial_size_keeps_the_concat_conv_and_a_second_run_changes_nothing(tmp_path):
    path = tmp_path / "g.onnx"
    feeds = _graph(path)
    model = onnx.load(str(path))
    for value in model.graph.input:
        value.type.tensor_type.shape.dim[2].dim_param, value.type.tensor_type.shape.dim[3].dim_param = "h", "w"
    onnx.save(model, str(path))
    result = align_for_blocked_layout(path)
    assert (result.leaky_relus_rewritten, result.convs_padded, result.convs_left_unaligned) == (1, 0, 2)
    again = align_for_blocked_layout(path)
    assert (again.leaky_relus_rewritten, again.convs_padded) == (0, 0)
    assert len(_run(path, feeds)) == 4


def test_a_graph_the_rewrite_cannot_read_is_kept_byte_for_byte(tmp_path):
    path = tmp_path / "broken.onnx"
    path.write_bytes(b"not an onnx file")
    result = align_for_blocked_layout(path)
    assert result.error and path.read_bytes() == b"not an onnx file"


def test_a_concat_along_another_axis_is_left_alone(tmp_path):
    rng = np.random.default_rng(1)
    inputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, 21, 3, 10]) for n in ("a", "b")]
    weights = [numpy_helper.from_array(rng.standard_normal((16, 21, 3, 3)).astype(np.float32), "w")]
    nodes = [helper.make_node("Concat", ["a", "b"], ["rows"], axis=2),  # stacks rows, not channels
             helper.make_node("Conv", ["rows", "w"], ["y"], pads=[1, 1, 1, 1])]
    graph = helper.make_graph(nodes, "g", inputs, [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)], weights)
    path = tmp_path / "rows.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    result = align_for_blocked_layout(path)
    assert (result.convs_padded, result.error) == (0, None)
