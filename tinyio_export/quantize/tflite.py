"""Dynamic-range int8 of a LiteRT `.tflite` with ai-edge-quantizer (the quantizer for converted LiteRT models,
installed with litert-torch), optionally keeping the first layers in float.

Dynamic-range int8 stores the weights as int8 and quantizes each activation at run time. The file is
quantized from the fp32 `.tflite` itself (no second conversion), so the layers kept in float are named by the
ops' output tensors, which litert-torch names after the torch module path
(`..._Named/.../RepBlock_stem/torch.nn.modules.conv.Conv2d_fused;1`).
"""
from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Sequence

from ..artifact_contents import TFLITE_WEIGHT_OPS
from .fp16 import layer_of

WEIGHT_OPS = TFLITE_WEIGHT_OPS  # the ops whose weights dynamic-range quantization stores as int8


def _module_path(tensor_name: str) -> list[str]:
    """The torch attribute names of an op's output tensor name: `a.B_net/c.D_stem/e.F_fused;1` -> [net, stem,
    fused]. The first component is the exported root module, which has no attribute name."""
    components = tensor_name.split(";")[0].split("/")[1:]
    return [c.rsplit(".", 1)[-1].split("_", 1)[-1] for c in components]


def tflite_layer_groups(data: bytes) -> list[tuple[str, list[str]]]:
    """The weight-bearing ops of a `.tflite` in graph order, grouped by layer: (layer, the ops' output tensor
    names). A layer is named from the op's weight tensor as `fp16.layer_groups` names it (the module path up to
    its last numeric part: `stages.1.0`, `stem`), after dropping the wrapper modules every path shares."""
    from ai_edge_litert import schema_py_generated as schema

    model = schema.ModelT.InitFromPackedBuf(data, 0)
    graph = model.subgraphs[0]
    op_names = {v: k for k, v in vars(schema.BuiltinOperator).items() if not k.startswith("_")}
    outputs: list[str] = []  # each weight op's output tensor: its scope for the quantizer
    paths: list[list[str]] = []  # each weight op's module path, from its weight tensor's name
    for op in graph.operators:
        code = model.operatorCodes[op.opcodeIndex]
        if op_names.get(max(code.builtinCode, code.deprecatedBuiltinCode)) in WEIGHT_OPS:
            outputs.append(graph.tensors[op.outputs[0]].name.decode())
            paths.append(_module_path(graph.tensors[op.inputs[1]].name.decode()))
    named = [p for p in paths if p]
    shared = 0  # the wrappers' attributes every path starts with (`net.net.` for the 2-D graph form)
    while named and all(len(p) > shared + 1 and p[shared] == named[0][shared] for p in named):
        shared += 1
    groups: list[tuple[str, list[str]]] = []
    for name, path in zip(outputs, paths):
        layer = layer_of(".".join(path[shared:]) + ".weight") if path else None
        if not groups or (layer is not None and groups[-1][0] != layer):
            groups.append((layer or "graph", []))
        groups[-1][1].append(name)  # an op whose weight has no module path joins the layer before it
    return groups


def quantize_dynamic(float_data: bytes, keep_float: Sequence[str] = ()) -> bytes:
    """Dynamic-range int8 (channelwise int8 weights, float activations quantized at run time) of the fp32
    flatbuffer `float_data`; the ops whose output tensor is named in `keep_float` stay float."""
    from ai_edge_quantizer import qtyping, quantizer
    from ai_edge_quantizer.algorithm_manager import AlgorithmName

    every_op = qtyping.TFLOperationName.ALL_SUPPORTED
    quant = quantizer.Quantizer(bytearray(float_data))
    quant.add_dynamic_config(".*", every_op, num_bits=8)
    if keep_float:  # the latest matching scope wins: these ops get no quantization (an op's scope: "output;")
        scope = "^(?:" + "|".join(re.escape(name) for name in keep_float) + ");$"
        quant.update_quantization_recipe(scope, every_op, None, AlgorithmName.NO_QUANTIZE)
    with contextlib.redirect_stderr(io.StringIO()):  # its model-modifier progress bar ignores the flag in 0.10
        result = quant.quantize(enable_progress_bar=False, enable_progress_report=False)
    return bytes(result.quantized_model)
