"""Comparing an artifact with one exported afresh from the checkpoint: what differs, one line each (empty: nothing).

Pure functions over files; `recompute` decides which comparison a format gets (docs/ci.md, "What a PASS proves").

* `onnx_graph_problems`: two ONNX graphs node for node, independent of node order and tensor names: every
  tensor gets a signature built from the op that computes it, its attributes and its inputs' signatures (graph
  inputs by position, constants by shape), so an added, removed or rewired node, a changed op or attribute is
  named; constants are then compared value for value. Q/DQ pairs on activations can be skipped and quantized
  constants read dequantized (`dequantize=True`: what an int8 file computes in float), each within half its
  quantization step of the fresh float constant.
* `archive_problems`: TorchScript / lite archives member by member (code, constants, tensors, bytecode, extra
  files), without the archive's folder name (the temporary file name it was saved under), its random
  serialization id and its debug tables (source ranges for error messages, never executed).
* `ort_problems`: two ORT-format files by their graphs (nodes, initializers, metadata): the converter writes some
  tables in hash order.
* `mil_problems`: two Core ML packages by their ML Program op for op (types, names, inputs, const values) and the
  rest of their spec (I/O, metadata); the package's manifest holds random identifiers.
* `byte_problems`: files that must be identical.
"""
from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

SHOWN = 3  # differing items named in a message


def byte_problems(got: Path, want: Path, what: str = "a fresh export") -> list[str]:
    """Identical bytes, else where they first differ."""
    a, b = Path(got).read_bytes(), Path(want).read_bytes()
    if a == b:
        return []
    n = min(len(a), len(b))
    first = next((i for i in range(n) if a[i] != b[i]), n)
    return [f"its bytes differ from {what}'s from byte {first:,} on ({len(a):,} bytes here, {len(b):,} there)"]


# ------------------------------------------------------------------------------------------------ ONNX
def _attr_value(attr: Any) -> Any:
    from onnx import helper, numpy_helper

    value = helper.get_attribute_value(attr)
    if hasattr(value, "dims") and hasattr(value, "data_type"):  # a TensorProto (Constant's value)
        array = numpy_helper.to_array(value)
        return ("tensor", str(array.dtype), array.shape, hashlib.sha256(array.tobytes()).hexdigest())
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, list):
        return tuple(v.decode("utf-8", "replace") if isinstance(v, bytes) else v for v in value)
    return value


def _digest(*parts: Any) -> str:
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]


class _Graph:
    """An ONNX graph as signatures: tensor -> signature, node -> (signature, op, name, input signatures)."""

    QDQ = ("QuantizeLinear", "DequantizeLinear")

    def __init__(self, model: Any, dequantize: bool, relu_free: bool = False) -> None:
        from onnx import helper, numpy_helper

        from ..onnx_file import topological_sort

        graph = model.graph
        topological_sort(graph)  # a quantizer may list a DequantizeLinear before the QuantizeLinear it reads
        self.model = model
        self.consts: dict[str, np.ndarray] = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
        self.steps: dict[str, np.ndarray] = {}  # a dequantized constant's quantization step, broadcast to it
        self.sig: dict[str, str] = {"": "absent"}
        self.values: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}  # constant -> (value, its step or None)
        self.quant: dict[str, tuple[str, int | None]] = {}  # dequantized constant -> (stored type, channel axis)
        self.q_params: dict[str, tuple[Any, ...] | None] = {}  # QuantizeLinear output -> its (scale, zero, axis)
        self.activation_qdq: list[str] = []
        self.relu_on: set[str] = set()  # (relu_free) signatures of the tensors a Relu reads
        self.clamp_on: set[str] = set()  # (dequantize) tensors whose QuantizeLinear clamps at zero, as a Relu does
        self.problems: list[str] = []
        for i, inp in enumerate(i for i in graph.input if i.name not in self.consts):
            self.sig[inp.name] = f"input:{i}"
        for name, value in self.consts.items():
            self._constant(name, value)
        self.nodes: list[tuple[str, str, str, tuple[str, ...]]] = []  # (signature, op, name, input tensors)
        for node in graph.node:
            if dequantize and node.op_type in self.QDQ and self._fold_qdq(node):
                continue
            if relu_free and node.op_type == "Relu" and node.input[0] in self.sig:
                self.relu_on.add(self.sig[node.input[0]])
                self.sig[node.output[0]] = self.sig[node.input[0]]
                continue
            if node.op_type == "Constant" and len(node.output) == 1 and not node.input:
                value = helper.get_attribute_value(node.attribute[0]) if node.attribute else None
                if value is not None and hasattr(value, "dims"):
                    self._constant(node.output[0], numpy_helper.to_array(value))
                    continue
            inputs = tuple(self.sig.get(name, f"unknown:{name}") for name in node.input)
            attrs = tuple(sorted((a.name, _attr_value(a)) for a in node.attribute))
            signature = _digest(node.op_type, node.domain, attrs, inputs)
            self.nodes.append((signature, node.op_type, node.name or node.output[0], tuple(node.input)))
            for k, out in enumerate(node.output):
                self.sig[out] = _digest(signature, k)
        self.outputs = tuple(self.sig.get(o.name, f"unknown:{o.name}") for o in graph.output)

    def _constant(self, name: str, value: np.ndarray, step: np.ndarray | None = None) -> None:
        kind = "float" if value.dtype.kind == "f" else str(value.dtype)
        self.sig[name] = _digest("const", kind, tuple(value.shape))
        self.values[name] = (value, step)

    def _fold_qdq(self, node: Any) -> bool:
        """Read a DequantizeLinear of a constant as the float constant it stands for, and skip an activation's
        Q/DQ pair (the tensor keeps its float signature); False when the node is neither."""
        if node.op_type == "DequantizeLinear" and node.input[0] in self.consts:
            q = self.consts[node.input[0]].astype(np.float64)
            scale = self.consts.get(node.input[1]) if len(node.input) > 1 else None
            zero = self.consts.get(node.input[2]) if len(node.input) > 2 and node.input[2] else None
            if scale is None:
                return False
            scale = np.asarray(scale, np.float64)
            zero = np.zeros_like(scale) if zero is None else np.asarray(zero, np.float64)
            axis = next((a.i for a in node.attribute if a.name == "axis"), 1)
            if scale.ndim == 1 and q.ndim > 1:
                shape = [1] * q.ndim
                shape[axis] = -1
                scale, zero = scale.reshape(shape), zero.reshape(shape)
            if not (np.isfinite(scale).all() and (scale > 0).all()):
                self.problems.append(f"{node.name}: a quantization scale that is not a finite number > 0")
            value = (q - zero) * scale
            self._constant(node.output[0], value, np.broadcast_to(np.abs(scale), value.shape))
            per_channel = scale.ndim > 0 and scale.size > 1
            self.quant[node.output[0]] = (str(self.consts[node.input[0]].dtype),
                                          (axis % q.ndim if q.ndim > 1 else 0) if per_channel else None)
            return True
        source = node.input[0]
        if node.op_type == "DequantizeLinear":  # of an activation: it must undo the QuantizeLinear it reads
            if source not in self.q_params or not _same_params(self.q_params[source], self._q_params(node)):
                self.problems.append(f"{node.name or node.output[0]}: a DequantizeLinear of an activation that does "
                                     "not undo a QuantizeLinear (no QuantizeLinear before it, or another scale or "
                                     "zero point: a gain or an offset hidden in a Q/DQ pair)")
        if node.op_type == "QuantizeLinear":
            self.q_params[node.output[0]] = self._q_params(node)
            scale = self.consts.get(node.input[1]) if len(node.input) > 1 else None
            if scale is not None and not (np.isfinite(scale).all() and (np.asarray(scale) > 0).all()):
                self.problems.append(f"{node.name}: a quantization scale that is not a finite number > 0")
            zero = self.consts.get(node.input[2]) if len(node.input) > 2 and node.input[2] else None
            if zero is not None and zero.dtype.kind in "iu" and (zero == np.iinfo(zero.dtype).min).all() \
                    and source in self.sig:
                self.clamp_on.add(self.sig[source])  # the quantizer drops a Relu its range makes redundant
            self.activation_qdq.append(node.name)
        if source in self.sig:
            self.sig[node.output[0]] = self.sig[source]
            return True
        return False

    def _q_params(self, node: Any) -> tuple[Any, ...] | None:
        """A Q or DQ node's (scale, zero point, axis), constants only (None when one is computed)."""
        scale = self.consts.get(node.input[1]) if len(node.input) > 1 else None
        has_zero = len(node.input) > 2 and bool(node.input[2])
        zero = self.consts.get(node.input[2]) if has_zero else None
        if scale is None or (has_zero and zero is None):
            return None
        axis = next((a.i for a in node.attribute if a.name == "axis"), 1)
        return scale, zero, axis if scale.size > 1 else None


def _same_params(a: tuple[Any, ...] | None, b: tuple[Any, ...] | None) -> bool:
    if a is None or b is None or a[2] != b[2]:
        return False
    (sa, za, _), (sb, zb, _) = a, b
    same_zero = (za is None and zb is None) or (za is not None and zb is not None and za.dtype == zb.dtype
                                                 and np.array_equal(za, zb))
    return sa.shape == sb.shape and np.array_equal(sa, sb) and same_zero


def _io_signature(model: Any) -> tuple[list[tuple], list[tuple], dict[str, int], int]:
    """What a caller of the file sees: its inputs and outputs (name, element type, dims; an initializer listed
    as an input is an input a caller can set), the opsets it is read with, its IR version."""
    def rows(values: Any) -> list[tuple]:
        out = []
        for v in values:
            t = v.type.tensor_type
            dims = tuple(d.dim_param or (int(d.dim_value) if d.HasField("dim_value") else "?") for d in t.shape.dim)
            out.append((v.name, int(t.elem_type), dims if t.HasField("shape") else None))
        return out

    return (rows(model.graph.input), rows(model.graph.output),
            {o.domain or "ai.onnx": int(o.version) for o in model.opset_import}, int(model.ir_version))


def io_problems(a: Any, b: Any) -> list[str]:
    """How the interface of ONNX model `a` differs from `b`'s (`_io_signature`), one line each."""
    (ia, oa, opa, ira), (ib, ob, opb, irb) = _io_signature(a), _io_signature(b)
    problems = []
    for label, x, y in (("inputs", ia, ib), ("outputs", oa, ob)):
        if x != y:
            problems.append(f"its graph {label} differ from a fresh export's ({_rows_text(x)} here, {_rows_text(y)} "
                            "there)")
    if opa != opb or ira != irb:
        differ = sorted(k for k in set(opa) | set(opb) if opa.get(k) != opb.get(k))
        problems.append("its opsets or IR version differ from a fresh export's ("
                        + ", ".join(f"{k} {opa.get(k)} vs {opb.get(k)}" for k in differ[:SHOWN])
                        + (f"; IR {ira} vs {irb}" if ira != irb else "") + ")")
    return problems


def _rows_text(rows: list[tuple]) -> str:
    shown = ", ".join(f"{name}:{kind}{list(dims) if dims is not None else ''}" for name, kind, dims in rows[:SHOWN])
    return "[" + shown + (f", … {len(rows)} in all" if len(rows) > SHOWN else "") + "]"


def _int32_bias_problems(model: Any) -> list[str]:
    """Each int32 constant a QDQ file dequantizes must be the bias of a Conv / Gemm with the scale ONNX Runtime
    gives it: its input's activation scale times its weight's scale (so a coarse scale cannot hide a changed bias
    within 'half a step')."""
    from onnx import numpy_helper

    graph = model.graph
    consts = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    producer = {out: node for node in graph.node for out in node.output}

    def dq_scale(name: str) -> np.ndarray | None:
        node = producer.get(name)
        if node is None or node.op_type != "DequantizeLinear" or len(node.input) < 2:
            return None
        return consts.get(node.input[1])

    biases = {n.output[0]: n for n in graph.node if n.op_type == "DequantizeLinear" and n.input[0] in consts
              and consts[n.input[0]].dtype == np.int32}
    good = set()
    for node in graph.node:
        if node.op_type not in ("Conv", "ConvTranspose", "Gemm") or len(node.input) < 3 or node.input[2] not in biases:
            continue
        s_bias, s_x, s_w = dq_scale(node.input[2]), dq_scale(node.input[0]), dq_scale(node.input[1])
        if s_bias is None or s_x is None or s_w is None or s_x.size != 1:
            continue
        want = np.asarray(s_x, np.float64).reshape(()) * np.asarray(s_w, np.float64)
        if np.shape(s_bias) == np.shape(want) or np.size(want) == 1:
            if np.allclose(np.asarray(s_bias, np.float64), want, rtol=1e-4, atol=0):
                good.add(node.input[2])
    bad = sorted(set(biases) - good)
    return [f"{len(bad)} int32 constant(s) that are not a Conv or Gemm bias with its input's scale times its "
            f"weight's, from {', '.join(bad[:SHOWN])}"] if bad else []


def onnx_graph_problems(got: Path, want: Path, *, dequantize: bool = False, metadata: bool = True) -> list[str]:
    """How the graph of `got` differs from `want`'s (node for node, constants value for value), and their
    metadata_props (when `metadata`). With `dequantize`, `got` is read as the float graph its Q/DQ nodes encode
    (see the module docstring) and each of its constants may differ from `want`'s by half its step."""
    import onnx

    a, b = onnx.load(str(got)), onnx.load(str(want))
    problems = []
    if metadata:
        problems += metadata_problems({p.key: p.value for p in a.metadata_props},
                                      {p.key: p.value for p in b.metadata_props}, "its metadata_props")
    # int8: ONNX Runtime's quantizer drops a Relu whose clamp at zero the next QuantizeLinear's range does anyway,
    # so Relus are left out of the signatures and each of the fresh graph's is looked for as a Relu or such a clamp
    problems += io_problems(a, b)
    if dequantize:
        problems += _int32_bias_problems(a)
    ga, gb = _Graph(a, dequantize, relu_free=dequantize), _Graph(b, False, relu_free=dequantize)
    problems += ga.problems[:SHOWN] + ([f"… ({len(ga.problems)} such nodes in all)"] if len(ga.problems) > SHOWN
                                       else [])
    lost = gb.relu_on - ga.relu_on - ga.clamp_on
    if lost:
        problems.append(f"{len(lost)} of a fresh export's Relu(s) neither kept nor clamped at zero by a quantizer")
    want_nodes = {s: (op, name) for s, op, name, _ in gb.nodes}
    got_nodes = {s: (op, name) for s, op, name, _ in ga.nodes}
    extra = [(op, name) for s, op, name, _ in ga.nodes if s not in want_nodes]
    missing = [(op, name) for s, op, name, _ in gb.nodes if s not in got_nodes]
    if extra:
        problems.append(f"{len(extra)} node(s) a fresh export does not have, from "
                        + ", ".join(f"{op} {name!r}" for op, name in extra[:SHOWN]))
    if missing:
        problems.append(f"{len(missing)} node(s) of a fresh export are not there (or compute other inputs), from "
                        + ", ".join(f"{op} {name!r}" for op, name in missing[:SHOWN]))
    if not extra and not missing and len(ga.nodes) != len(gb.nodes):
        problems.append(f"{len(ga.nodes)} nodes against a fresh export's {len(gb.nodes)}")
    if ga.outputs != gb.outputs:
        problems.append("its output is not computed as a fresh export's is")
    problems += _constant_problems(ga, gb, dequantize)
    return problems


def _constant_problems(ga: _Graph, gb: _Graph, dequantize: bool) -> list[str]:
    """The constants each node reads, paired through the nodes (same signature, same input position), compared
    value for value: exactly, or a dequantized one within half its quantization step."""
    fresh: dict[str, list[tuple[str, ...]]] = {}
    for signature, _, _, inputs in gb.nodes:
        fresh.setdefault(signature, []).append(inputs)
    differ: list[str] = []
    coarse: list[str] = []
    for signature, _, _, inputs in ga.nodes:
        if not fresh.get(signature):
            continue
        want_inputs = fresh[signature].pop(0)
        for name, other in zip(inputs, want_inputs):
            if name not in ga.values or other not in gb.values:
                continue
            (value, step), (want, _) = ga.values[name], gb.values[other]
            if value.shape != want.shape:
                ok = False
            elif step is not None and dequantize:
                bound = step / 2 + 1e-6 * float(np.abs(want).max(initial=0.0)) + 1e-12
                ok = bool(np.all(np.abs(value.astype(np.float64) - want.astype(np.float64)) <= bound))
                if ok and not _step_is_the_quantizers(step, want, *ga.quant.get(name, ("int32", None))) \
                        and name not in coarse:
                    coarse.append(name)
            else:
                ok = value.dtype == want.dtype and np.array_equal(value, want)
            if not ok and name not in differ:
                differ.append(name)
    problems = [f"{len(differ)} constant(s) differ from a fresh export's, from {', '.join(differ[:SHOWN])}"] \
        if differ else []
    if coarse:
        problems.append(f"{len(coarse)} constant(s) stored with a coarser step than the quantizer gives the fresh "
                        f"export's values (max |w| / 127 per channel), from {', '.join(coarse[:SHOWN])}")
    return problems


def _step_is_the_quantizers(step: np.ndarray, want: np.ndarray, stored: str, axis: int | None) -> bool:
    """An int8 / uint8 constant's step is at most what ONNX Runtime's (and `quantize.weight_only`'s) quantizer
    derives from the fresh float values: max |w| / 127, per channel along `axis` (per tensor when None); a zero
    channel is held by the half-step bound alone. int32 biases are held to their scale rule
    (`_int32_bias_problems`)."""
    if stored not in ("int8", "uint8"):
        return True
    w = np.abs(np.asarray(want, np.float64))
    if axis is None or w.ndim == 0:
        derived = np.full(w.shape, w.max(initial=0.0) / 127)
    else:
        others = tuple(k for k in range(w.ndim) if k != axis)
        derived = np.broadcast_to(w.max(axis=others, keepdims=True) / 127 if others else w / 127, w.shape)
    s = np.asarray(step, np.float64)
    return bool(np.all((derived <= 0) | (s <= derived * (1 + 1e-4) + 1e-30)))


def metadata_problems(got: Mapping[str, str], want: Mapping[str, str], where: str) -> list[str]:
    """Every key missing, added or different, one line for all."""
    missing = sorted(set(want) - set(got))
    extra = sorted(set(got) - set(want))
    differ = sorted(k for k in set(got) & set(want) if str(got[k]) != str(want[k]))
    parts = []
    for label, keys in (("missing", missing), ("not written by the exporter", extra), ("different", differ)):
        if keys:
            shown = ", ".join(f"{k}={str(got.get(k, want.get(k)))[:40]!r}" if label == "different" else k
                              for k in keys[:SHOWN])
            parts.append(f"{label}: {shown}" + (f" … ({len(keys)} in all)" if len(keys) > SHOWN else ""))
    return [f"{where} differ from what the exporter writes for this checkpoint ({'; '.join(parts)})"] if parts else []


# ------------------------------------------------------------------------------------------------ archives
IGNORED_MEMBERS = (".data/serialization_id",)


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        out = {}
        for name in archive.namelist():
            rel = name.split("/", 1)[1] if "/" in name else name
            if rel in IGNORED_MEMBERS or rel.endswith(".debug_pkl"):
                continue
            out[rel] = archive.read(name)
        return out


def archive_problems(got: Path, want: Path) -> list[str]:
    """Member for member (module docstring: what is left out and why)."""
    a, b = _members(got), _members(want)
    extra, missing = sorted(set(a) - set(b)), sorted(set(b) - set(a))
    differ = sorted(k for k in set(a) & set(b) if a[k] != b[k])
    problems = []
    for label, keys in (("members a fresh export does not have", extra), ("members missing", missing),
                        ("members that differ", differ)):
        if keys:
            problems.append(f"{len(keys)} {label}: {', '.join(keys[:SHOWN])}")
    return problems


# ------------------------------------------------------------------------------------------------ ORT
def _ort_content(path: Path) -> dict[str, Any]:
    from onnxruntime.tools.ort_format_model.ort_flatbuffers_py.fbs import InferenceSession

    def text(value: Any) -> Any:
        return value.decode() if isinstance(value, bytes) else value

    data = Path(path).read_bytes()
    session = InferenceSession.InferenceSession.GetRootAsInferenceSession(data, 0)
    model = session.Model()
    graph = model.Graph()
    nodes = []
    for i in range(graph.NodesLength()):
        node = graph.Nodes(i)
        attrs = []
        for j in range(node.AttributesLength()):
            a = node.Attributes(j)
            attrs.append((text(a.Name()), a.Type(), a.I(), a.F(), text(a.S()),
                          tuple(a.Ints(k) for k in range(a.IntsLength())),
                          tuple(a.Floats(k) for k in range(a.FloatsLength()))))
        nodes.append((text(node.OpType()), text(node.Domain()), node.SinceVersion(), text(node.Name()),
                      tuple(text(node.Inputs(k)) for k in range(node.InputsLength())),
                      tuple(text(node.Outputs(k)) for k in range(node.OutputsLength())), tuple(sorted(attrs))))
    inits = {}
    for i in range(graph.InitializersLength()):
        t = graph.Initializers(i)
        raw = t.RawDataAsNumpy().tobytes() if t.RawDataLength() else b""
        inits[text(t.Name())] = (tuple(t.Dims(k) for k in range(t.DimsLength())), t.DataType(),
                                 hashlib.sha256(raw).hexdigest())
    meta = {text(model.MetadataProps(i).Key()): text(model.MetadataProps(i).Value())
            for i in range(model.MetadataPropsLength())}
    return {"nodes": nodes, "initializers": inits, "metadata": meta,
            "inputs": [text(graph.Inputs(i)) for i in range(graph.InputsLength())],
            "outputs": [text(graph.Outputs(i)) for i in range(graph.OutputsLength())]}


def ort_problems(got: Path, want: Path) -> list[str]:
    """The graphs of two .ort files: nodes (in order), initializers, inputs, outputs, metadata."""
    a, b = _ort_content(got), _ort_content(want)
    problems = metadata_problems(a["metadata"], b["metadata"], "its metadata")
    nodes_a, nodes_b = a["nodes"], b["nodes"]
    if nodes_a != nodes_b:
        first = next((i for i, (x, y) in enumerate(zip(nodes_a, nodes_b)) if x != y), min(len(nodes_a), len(nodes_b)))
        shown = nodes_a[first][:1] + nodes_a[first][3:4] if first < len(nodes_a) else ("(none)",)
        problems.append(f"its nodes differ from a fresh conversion's from node {first} on "
                        f"({' '.join(map(str, shown))}; {len(nodes_a)} nodes here, {len(nodes_b)} there)")
    differ = sorted(k for k in set(a["initializers"]) | set(b["initializers"])
                    if a["initializers"].get(k) != b["initializers"].get(k))
    if differ:
        problems.append(f"{len(differ)} initializer(s) differ, from {', '.join(differ[:SHOWN])}")
    if (a["inputs"], a["outputs"]) != (b["inputs"], b["outputs"]):
        problems.append("its graph inputs or outputs differ")
    return problems


# ------------------------------------------------------------------------------------------------ Core ML
_MIL: dict[tuple[str, str], tuple[list[tuple], bytes]] = {}  # (package, its tree hash) -> ops, serialized spec


def _mil_ops(path: Path) -> tuple[list[tuple], Any]:
    """The package's ML Program as (function, op type, name, inputs, outputs, const value) rows, and its spec; read
    once per content (a fresh package is compared with every verify of a process)."""
    from coremltools.proto import Model_pb2

    from ..util.files import tree_sha256

    key = (str(Path(path).resolve()), tree_sha256(path))
    if key not in _MIL:
        ops, spec = _read_mil_ops(Path(path))
        _MIL[key] = (ops, spec.SerializeToString())
    ops, data = _MIL[key]
    spec = Model_pb2.Model()
    spec.ParseFromString(data)
    return ops, spec


def _read_mil_ops(path: Path) -> tuple[list[tuple], Any]:
    from ..util.mlpackage import _program, _spec

    model, spec = _spec(Path(path))
    program = _program(model, spec)
    ops = []
    for function_name, function in program.functions.items():
        for op in function.operations:
            inputs = tuple(sorted((key, tuple(v.name for v in value) if isinstance(value, (list, tuple))
                                   else value.name) for key, value in op.inputs.items()))
            value = op.outputs[0].val if op.op_type == "const" else None
            array = None if value is None else np.asarray(value)
            ops.append((function_name, op.op_type, op.name, inputs, tuple(o.name for o in op.outputs), array))
    return ops, spec


def mil_problems(got: Path, want: Path) -> list[str]:
    """The ML Programs op for op (type, name, inputs, outputs, const values) and the rest of the spec."""
    a, spec_a = _mil_ops(got)
    b, spec_b = _mil_ops(want)
    problems = []
    for i, (x, y) in enumerate(zip(a, b)):
        same_value = (x[5] is None and y[5] is None) or (
            x[5] is not None and y[5] is not None and x[5].dtype == y[5].dtype and x[5].shape == y[5].shape
            and np.array_equal(x[5], y[5]))
        if x[:5] != y[:5] or not same_value:
            what = "its value" if x[:5] == y[:5] else f"{y[1]} {y[2]!r} in a fresh conversion"
            problems.append(f"its ML Program differs from a fresh conversion's at op {i}: {x[1]} {x[2]!r} ({what})")
            break
    if len(a) != len(b):
        problems.append(f"its ML Program has {len(a)} ops, a fresh conversion {len(b)}")
    spec_a.ClearField("mlProgram")
    spec_b.ClearField("mlProgram")
    meta_a = dict(spec_a.description.metadata.userDefined)
    meta_b = dict(spec_b.description.metadata.userDefined)
    problems += metadata_problems(meta_a, meta_b, "its user-defined metadata")
    spec_a.description.metadata.ClearField("userDefined")
    spec_b.description.metadata.ClearField("userDefined")
    if spec_a.SerializeToString(deterministic=True) != spec_b.SerializeToString(deterministic=True):
        problems.append("its spec (inputs, outputs, descriptions, version) differs from a fresh conversion's")
    return problems


def first_lines(problems: Iterable[str], limit: int = 4) -> str:
    """Problems joined for one check message."""
    items = list(problems)
    return "; ".join(items[:limit]) + (f"; … ({len(items)} in all)" if len(items) > limit else "")
