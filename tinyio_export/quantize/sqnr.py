"""Per-layer quantization error: the SQNR of every quantized activation and weight (float vs QDQ model)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..onnx_file import CHANNEL_MEAN_PREFIX
from ..util.runs import ort_session


def per_layer_errors(float_path: Path, qdq_path: Path, windows: np.ndarray,
                     batch_size: int = 8) -> list[dict[str, Any]]:
    """Per quantized node of the float (pre-processed) model: SQNR (dB) of its quantized inputs and weights.

    `activation_sqnr_db`: each quantized input activation of the float model against its own QDQ round
    trip (the int8 model's scale and zero point applied to the float tensor); `weight_sqnr_db`: each
    quantized constant input (weights, scalars; not the int32 bias of Conv/Gemm) against its dequantized
    value, per channel along the DequantizeLinear's axis; `output_xmodel_sqnr_db`: the node's output in
    the int8 model (after its QDQ, if any) against the float model's tensor of that name (accumulated
    error); `score_db`: the lowest of its activation and weight SQNRs. Sorted worst (lowest score) first.

    Computed directly rather than with `qdq_loss_debug`: ORT's QDQ quantizer removes a Relu (Clip)
    that follows a quantized Conv/Gemm, the node writing the Relu's output name and the QuantizeLinear
    (zero point at the type's minimum) doing the clamping. qdq_loss_debug then pairs the pre-ReLU tensor
    with the post-QDQ one and reports the ReLU itself as quantization noise (~0 dB). Tensors that are
    identically zero in the float model (dead units) have no defined SQNR and are left out.
    """
    import onnx
    from onnx import numpy_helper

    fmodel, qmodel = onnx.load(str(float_path)), onnx.load(str(qdq_path))
    fnodes = {n.name: n for n in fmodel.graph.node}
    finit = {i.name: i for i in fmodel.graph.initializer}
    f_values = {i.name for i in fmodel.graph.input} | {o for n in fmodel.graph.node for o in n.output}
    qinit = {i.name: i for i in qmodel.graph.initializer}
    producer = {o: n for n in qmodel.graph.node for o in n.output}
    consumers: dict[str, list[Any]] = {}
    for n in qmodel.graph.node:
        for t in n.input:
            consumers.setdefault(t, []).append(n)

    def qparams(node: Any) -> tuple[np.ndarray, np.ndarray, int]:
        scale = numpy_helper.to_array(qinit[node.input[1]]).astype(np.float64)
        zp_init = qinit.get(node.input[2]) if len(node.input) > 2 and node.input[2] else None
        zp = numpy_helper.to_array(zp_init) if zp_init is not None else np.zeros(scale.shape, np.uint8)
        axis = next((a.i for a in node.attribute if a.name == "axis"), 1)  # ONNX default axis: 1
        return scale, zp, axis

    def per_axis(v: np.ndarray, ndim: int, axis: int) -> np.ndarray:
        if v.size == 1 or ndim == 0:
            return v.reshape(())
        shape = [1] * ndim
        shape[axis] = -1
        return v.reshape(shape)

    def dequantized_output(t: str) -> str | None:
        """The DequantizeLinear output that the QuantizeLinear of `t` feeds, if `t` is quantized."""
        for q in consumers.get(t, []):
            if q.op_type == "QuantizeLinear":
                for d in consumers.get(q.output[0], []):
                    if d.op_type == "DequantizeLinear":
                        return d.output[0]
        return None

    plans = []  # (node name, op, {activation: (scale, zp, axis)}, {weight: sqnr}, (float out, int8 out))
    for node in qmodel.graph.node:
        if node.op_type in ("QuantizeLinear", "DequantizeLinear") or node.name not in fnodes \
                or node.name.startswith(CHANNEL_MEAN_PREFIX):
            continue
        fnode = fnodes[node.name]
        acts: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
        weights: dict[str, float] = {}
        quantized = False
        for i, t in enumerate(node.input):
            dq = producer.get(t)
            if dq is None or dq.op_type != "DequantizeLinear":
                continue
            quantized = True
            src = dq.input[0]
            if src in qinit:  # a quantized constant
                if node.op_type in ("Conv", "ConvTranspose", "Gemm") and i == 2:
                    continue  # int32 bias (scale = input scale x weight scale): not a quantization choice
                fname = fnode.input[i] if i < len(fnode.input) else ""
                if fname not in finit:
                    continue
                ref = numpy_helper.to_array(finit[fname]).astype(np.float64)
                scale, zp, axis = qparams(dq)
                w = numpy_helper.to_array(qinit[src]).astype(np.float64)
                deq = (w - per_axis(zp.astype(np.float64), w.ndim, axis)) * per_axis(scale, w.ndim, axis)
                value = _sqnr_from_energies(float(np.sum(ref ** 2)), float(np.sum((ref - deq.reshape(ref.shape)) ** 2)))
                if value is not None:
                    weights[fname] = value
            else:
                q = producer.get(src)
                if q is not None and q.op_type == "QuantizeLinear" and q.input[0] in f_values:
                    acts[q.input[0]] = qparams(q)
        if not quantized or not (acts or weights):
            continue
        out = node.output[0] if node.output else ""
        q_out = dequantized_output(out) or out
        # the float tensor of that name: the output itself, or (a graph output, which the quantizer renames
        # to `<name>_QuantizeLinear_Input`) its DequantizeLinear output
        f_out = out if out in f_values else q_out if q_out in f_values else None
        plans.append((node.name, node.op_type, acts, weights, None if f_out is None else (f_out, q_out)))

    f_names = sorted({a for _, _, acts, _, _ in plans for a in acts} | {o[0] for *_, o in plans if o})
    q_names = sorted({o[1] for *_, o in plans if o})
    f_energy = {a: [0.0, 0.0] for a in f_names}  # activation: [signal, own-QDQ noise]
    x_energy = {o: [0.0, 0.0] for *_, o in plans if o}  # (float, int8) output: [signal, noise]
    act_params = {a: p for _, _, acts, _, _ in plans for a, p in acts.items()}
    f_run, q_run = (_with_outputs(m, names) for m, names in ((fmodel, f_names), (qmodel, q_names)))
    # without graph optimizations, so the QDQ pairs run as written (simulated int8)
    fs, qs = ort_session(f_run, optimize=False), ort_session(q_run, optimize=False)
    input_name = fs.get_inputs()[0].name
    for start in range(0, len(windows), int(batch_size)):
        feed = {input_name: np.ascontiguousarray(windows[start:start + int(batch_size)], dtype=np.float32)}
        fv = dict(zip(f_names, fs.run(f_names, feed))) if f_names else {}
        qv = dict(zip(q_names, qs.run(q_names, feed))) if q_names else {}
        for a, (scale, zp, axis) in act_params.items():
            x = fv[a].astype(np.float64)
            info = np.iinfo(zp.dtype)
            s, z = per_axis(scale, x.ndim, axis), per_axis(zp.astype(np.float64), x.ndim, axis)
            y = (np.clip(np.rint(x / s) + z, info.min, info.max) - z) * s
            f_energy[a][0] += float(np.sum(x ** 2))
            f_energy[a][1] += float(np.sum((x - y) ** 2))
        for (fo, qo), e in x_energy.items():
            x, y = fv[fo].astype(np.float64), qv[qo].astype(np.float64)
            e[0] += float(np.sum(x ** 2))
            e[1] += float(np.sum((x - y.reshape(x.shape)) ** 2))

    rows = []
    for name, op, acts, weights, outs in plans:
        act_db = {a: v for a in acts if (v := _sqnr_from_energies(*f_energy[a])) is not None}
        scores = [*act_db.values(), *weights.values()]
        if not scores:
            continue
        rows.append({"node": name, "op": op, "score_db": float(min(scores)),
                     "activation_sqnr_db": act_db, "weight_sqnr_db": weights,
                     "output_xmodel_sqnr_db": None if outs is None else _sqnr_from_energies(*x_energy[outs])})
    rows.sort(key=lambda r: r["score_db"])
    return rows


def _with_outputs(model: Any, names: Sequence[str]) -> bytes:
    """A copy of `model` (serialized) with the tensors `names` added to its graph outputs."""
    import onnx
    from onnx import TensorProto, helper

    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    present = {o.name for o in copy.graph.output}
    for name in names:
        if name not in present:
            copy.graph.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, None))
    return copy.SerializeToString()


def _sqnr_from_energies(signal: float, noise: float) -> float | None:
    """10 log10(signal / noise) (= 20 log10 |x| / |x - y|); None for a zero signal, at most 300 dB."""
    if not signal > 0:
        return None
    return float(10.0 * np.log10(signal / max(noise, signal * 1e-30)))


def quantized_node_names(qdq_model: Any) -> set[str]:
    """Names of the nodes of a QDQ model that read at least one DequantizeLinear output."""
    dq_outputs = {o for n in qdq_model.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    return {n.name for n in qdq_model.graph.node
            if n.op_type not in ("QuantizeLinear", "DequantizeLinear") and any(i in dq_outputs for i in n.input)}
