"""int8's structure check reads what the file computes, not only which nodes it has (issue 21, audit of round 3).

The int8 file is compared with a fresh export through its Q/DQ nodes: its float graph node for node, each weight
within half its quantization step. That left what a caller sees and what the Q/DQ numbers do unread, and each of
these tamperings (the manifest rehashed) passed `structure`: the input or output renamed (an app feeds `imu` by
name), an initializer made an input a caller can set, the batch dim fixed, the opset bumped (ops are read at
another version), a weight zeroed behind a huge scale (then "within half a step"), a bias zeroed the same way,
and a DequantizeLinear whose scale is 1.05 x its QuantizeLinear's (a gain hidden in a Q/DQ pair). Now the
interface is compared with the fresh export's, each stored step is bounded by what the quantizer derives from
the fresh weights (max |w| / 127 per channel), an int32 bias must carry its input's scale times its weight's,
and every activation DequantizeLinear must undo the QuantizeLinear it reads.
"""
import numpy as np
import onnx
import pytest
from _faults import copy_export, entry
from onnx import TensorProto, helper, numpy_helper

from tinyio_export import load_checkpoint
from tinyio_export.export.manifest import load_reference
from tinyio_export.verify.recompute import FreshExport, structure_check


def _structure(ckpt, art, manifest):
    x, y = load_reference(art)
    made = FreshExport(load_checkpoint(ckpt), x, y)
    try:
        return structure_check(entry(manifest, "int8"), art, made)
    finally:
        made.close()


def _inits(model):
    return {i.name: i for i in model.graph.initializer}


def _const_dq(model, dtype):
    inits = _inits(model)
    return next(n for n in model.graph.node if n.op_type == "DequantizeLinear" and n.input[0] in inits
                and inits[n.input[0]].data_type == dtype)


def _rename_input(model):
    graph = model.graph
    old = graph.input[0].name
    graph.input[0].name = "x"
    for node in graph.node:
        node.input[:] = ["x" if i == old else i for i in node.input]


def _rename_output(model):
    graph = model.graph
    old = graph.output[0].name
    graph.output[0].name = "y"
    for node in graph.node:
        node.output[:] = ["y" if o == old else o for o in node.output]


def _initializer_as_input(model):
    scale = _inits(model)[_const_dq(model, TensorProto.INT8).input[1]]
    model.graph.input.append(helper.make_tensor_value_info(scale.name, scale.data_type, list(scale.dims)))


def _fixed_batch(model):
    dim = model.graph.input[0].type.tensor_type.shape.dim[0]
    dim.ClearField("dim_param")
    dim.dim_value = 1


def _opset_bumped(model):
    model.opset_import[0].version += 1


def _zero_behind_a_huge_scale(model, dtype):
    node = _const_dq(model, dtype)
    inits = _inits(model)
    q, scale = numpy_helper.to_array(inits[node.input[0]]), numpy_helper.to_array(inits[node.input[1]])
    inits[node.input[0]].CopyFrom(numpy_helper.from_array(np.zeros_like(q), node.input[0]))
    inits[node.input[1]].CopyFrom(numpy_helper.from_array((scale * 1e6).astype(scale.dtype), node.input[1]))


def _gain_in_a_qdq_pair(model):
    inits = _inits(model)
    node = [n for n in model.graph.node if n.op_type == "DequantizeLinear" and n.input[0] not in inits][-1]
    scale = numpy_helper.to_array(inits[node.input[1]])
    model.graph.initializer.append(numpy_helper.from_array((scale * 1.05).astype(scale.dtype), "gain_scale"))
    node.input[1] = "gain_scale"


CASES = {
    "input renamed": (_rename_input, "graph inputs differ"),
    "output renamed": (_rename_output, "graph outputs differ"),
    "an initializer made an input": (_initializer_as_input, "graph inputs differ"),
    "batch fixed at 1": (_fixed_batch, "graph inputs differ"),
    "opset bumped": (_opset_bumped, "opsets or IR version differ"),
    "a weight zeroed behind a huge scale": (lambda m: _zero_behind_a_huge_scale(m, TensorProto.INT8),
                                            "coarser step than the quantizer gives"),
    "a bias zeroed behind a huge scale": (lambda m: _zero_behind_a_huge_scale(m, TensorProto.INT32),
                                          "int32 constant(s) that are not a Conv or Gemm bias"),
    "a gain hidden in a Q/DQ pair": (_gain_in_a_qdq_pair, "does not undo a QuantizeLinear"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_an_int8_file_that_computes_or_reads_otherwise_fails_structure(tmp_path, case):
    edit, words = CASES[case]
    ckpt, art, manifest = copy_export(tmp_path)
    path = art / entry(manifest, "int8")["path"]
    model = onnx.load(str(path))
    edit(model)
    onnx.save(model, str(path))
    check = _structure(ckpt, art, manifest)
    assert check.status == "failed" and words in check.message, check.message


def test_the_untampered_int8_file_passes_the_stricter_structure(tmp_path, monkeypatch):
    """The rules above hold for what the quantizer writes (a new process: nothing of this session's export kept)."""
    from tinyio_export.export import fresh

    ckpt, art, manifest = copy_export(tmp_path)
    monkeypatch.setattr(fresh, "_KEPT", {})
    check = _structure(ckpt, art, manifest)
    assert check.status == "passed", check.message
