"""int8 weights for the nodes the int8 search keeps in float: their activations stay float, their weights do not.

The search (`search.quantize_int8`) keeps the nodes whose int8 activations cost the most accuracy in float. Left
as they are, those nodes also keep their float32 weights, and on a real-walk checkpoint they are the large convs:
45 float nodes made the int8 file 0.92 x the fp32 one. Their weights quantize well (per output channel, int8
weights with 16-bit activations move the bundled model's outputs by a per-window p90 of 0.029 m/s against 0.187
with 8-bit activations: the activations are the error, docs/export.md), so each such node reads its weight
through a DequantizeLinear of a per-channel symmetric int8 initializer, as ONNX Runtime's own QDQ weights are
stored (LiteRT calls the same thing dynamic-range quantization). The node computes in float on the dequantized
weight: the file is small, the activations exact.
"""
from __future__ import annotations

from typing import Any, Iterable

import numpy as np

# weight input index and output-channel axis of each op's weight (Gemm: by transB, see `_channel_axis`)
_WEIGHT_INPUT = {"Conv": 1, "ConvTranspose": 1, "MatMul": 1, "Gemm": 1}


def _channel_axis(node: Any, weight: np.ndarray) -> int:
    """The axis of `weight` that indexes the node's output channels."""
    if node.op_type == "Conv":
        return 0
    if node.op_type == "ConvTranspose":
        return 1
    if node.op_type == "Gemm":
        trans_b = next((a.i for a in node.attribute if a.name == "transB"), 0)
        return 0 if trans_b else 1
    return weight.ndim - 1  # MatMul: [..., K, N]


def per_channel_int8(weight: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(int8 values, float32 scales): symmetric per-channel quantization along `axis`, scale = max |w| / 127."""
    moved = np.moveaxis(np.asarray(weight, np.float64), axis, 0)
    peak = np.abs(moved.reshape(len(moved), -1)).max(axis=1)
    scale = np.where(peak > 0, peak / 127.0, 1.0).astype(np.float32)
    shape = [-1] + [1] * (moved.ndim - 1)
    q = np.clip(np.round(moved / scale.astype(np.float64).reshape(shape)), -127, 127).astype(np.int8)
    return np.ascontiguousarray(np.moveaxis(q, 0, axis)), scale


def quantize_weights_only(model: Any, node_names: Iterable[str]) -> list[str]:
    """Give each named node with a float32 initializer weight an int8 per-channel weight read through a
    DequantizeLinear (in place, on an `onnx.ModelProto`); returns the names of the nodes changed. A weight another
    node also reads, or one that is not a float32 initializer, is left alone."""
    from onnx import TensorProto, helper, numpy_helper

    graph = model.graph
    wanted = set(node_names)
    inits = {i.name: i for i in graph.initializer}
    readers: dict[str, int] = {}
    for node in graph.node:
        for name in node.input:
            readers[name] = readers.get(name, 0) + 1
    changed: list[str] = []
    new_nodes: dict[str, Any] = {}  # node name -> the DequantizeLinear that feeds it
    for node in graph.node:
        index = _WEIGHT_INPUT.get(node.op_type)
        if node.name not in wanted or index is None or len(node.input) <= index:
            continue
        name = node.input[index]
        init = inits.get(name)
        if init is None or init.data_type != TensorProto.FLOAT or readers.get(name, 0) != 1:
            continue
        weight = numpy_helper.to_array(init)
        if weight.ndim < 2:
            continue
        axis = _channel_axis(node, weight)
        q, scale = per_channel_int8(weight, axis)
        graph.initializer.remove(init)
        graph.initializer.extend([
            numpy_helper.from_array(q, f"{name}_int8"),
            numpy_helper.from_array(scale, f"{name}_int8_scale"),
            numpy_helper.from_array(np.zeros_like(scale, np.int8), f"{name}_int8_zero_point"),
        ])
        new_nodes[node.name] = helper.make_node(
            "DequantizeLinear", [f"{name}_int8", f"{name}_int8_scale", f"{name}_int8_zero_point"], [name],
            name=f"{name}_DequantizeLinear_weight_only", axis=axis)
        changed.append(node.name)
    if new_nodes:  # each DequantizeLinear just before its node: the graph stays topologically sorted
        ordered = []
        for node in graph.node:
            if node.name in new_nodes:
                ordered.append(new_nodes[node.name])
            ordered.append(node)
        del graph.node[:]
        graph.node.extend(ordered)
    return changed
