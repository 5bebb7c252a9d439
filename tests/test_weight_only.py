"""int8 weights for the nodes the int8 search keeps in float (`quantize.weight_only`)."""
from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from tinyio_export.quantize.weight_only import per_channel_int8, quantize_weights_only


def _conv_gemm_model(rng: np.random.Generator) -> onnx.ModelProto:
    """x [1, 3, 16] -> Conv (8 channels, k3, scales that differ by 1000 x per channel) -> Flatten -> Gemm (transB)."""
    w = rng.normal(size=(8, 3, 3)).astype(np.float32) * np.logspace(-3, 0, 8, dtype=np.float32)[:, None, None]
    g = rng.normal(size=(2, 8 * 14)).astype(np.float32)
    nodes = [helper.make_node("Conv", ["x", "w", "b"], ["c"], name="conv"),
             helper.make_node("Flatten", ["c"], ["f"], name="flat"),
             helper.make_node("Gemm", ["f", "g"], ["y"], name="gemm", transB=1)]
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 16])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2])],
                              [numpy_helper.from_array(w, "w"), numpy_helper.from_array(np.zeros(8, np.float32), "b"),
                               numpy_helper.from_array(g, "g")])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


def _run(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, {"x": x})[0]


def test_per_channel_scales_follow_each_channel():
    w = np.array([[1.0, -0.5], [0.001, 0.0005], [0.0, 0.0]], np.float32)
    q, scale = per_channel_int8(w, 0)
    assert q.dtype == np.int8 and q[0, 0] == 127 and q[1, 0] == 127 and (q[2] == 0).all()
    assert np.allclose(scale, [1 / 127, 0.001 / 127, 1.0])
    assert np.abs(q * scale[:, None] - w).max() <= scale.max() / 2


def test_named_nodes_read_int8_weights_and_compute_in_float():
    rng = np.random.default_rng(0)
    model = _conv_gemm_model(rng)
    x = rng.normal(size=(1, 3, 16)).astype(np.float32)
    before = _run(model, x)
    changed = quantize_weights_only(model, ["conv", "gemm", "flat"])
    assert changed == ["conv", "gemm"]  # Flatten has no weight
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    assert "w" not in inits and "g" not in inits and inits["w_int8"].dtype == np.int8
    dq = [n for n in model.graph.node if n.op_type == "DequantizeLinear"]
    assert [n.output[0] for n in dq] == ["w", "g"]
    assert {a.name: a.i for a in dq[1].attribute}["axis"] == 0  # Gemm with transB: rows are output channels
    onnx.checker.check_model(model)
    # each weight within half its channel's step, so the output moves by little (and not by nothing)
    w = _conv_gemm_model(np.random.default_rng(0)).graph.initializer[0]
    original = numpy_helper.to_array(w)
    restored = inits["w_int8"] * inits["w_int8_scale"][:, None, None]
    assert (np.abs(restored - original).max(axis=(1, 2)) <= inits["w_int8_scale"] / 2 + 1e-12).all()
    after = _run(model, x)
    assert 0 < np.abs(after - before).max() < 0.02 * np.abs(before).max()


def test_a_shared_or_non_float_weight_is_left_alone():
    rng = np.random.default_rng(1)
    model = _conv_gemm_model(rng)
    model.graph.node.append(helper.make_node("Identity", ["w"], ["w_copy"], name="reads_w_too"))
    assert quantize_weights_only(model, ["conv"]) == []
    assert quantize_weights_only(model, ["nothing"]) == []
