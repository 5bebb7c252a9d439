"""int8 search (activation type, calibration method, per-layer error, greedy exclusion) and fp16, on the
small export of test_export (random weights: the ATE criterion is tested as a mechanism with fake ate_fns)."""
from pathlib import Path

import numpy as np
import onnx
import pytest
from test_export import SMALL, planar_int8_unexcluded, small_export

from tinyio_export.export.manifest import load_reference
from tinyio_export.onnx_file import build_metadata, read_metadata
from tinyio_export.quantize import (
    WindowReader,
    calibration_windows,
    convert_fp16,
    default_ate_fn,
    layer_groups,
    per_layer_errors,
    pre_process,
    quantize_int8,
    quantize_qdq,
    search_fp16,
)
from tinyio_export.util.runners import onnxruntime_runner


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from tinyio_runtime.ronin import load_sequences

    root, ckpt, data, out, manifest = small_export()
    seqs = load_sequences(data)
    windows = calibration_windows(seqs, 200, 10, max_windows=64)
    return {
        "onnx": out / "tinyio.onnx",
        "out": out,
        "seqs": seqs,
        "windows": windows,
        "work": tmp_path_factory.mktemp("q"),
        "meta": build_metadata(SMALL, manifest["source_checkpoint"]["sha256"], "int8"),
    }


def _quantized_convs(path) -> int:
    model = onnx.load(str(path))
    dq = {o for n in model.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    return sum(1 for n in model.graph.node if n.op_type == "Conv" and n.input[0] in dq)


def test_calibration_windows_and_reader(setup):
    w = setup["windows"]
    assert w.shape == (64, 6, 200) and w.dtype == np.float32
    assert np.isfinite(w).all() and abs(float(w[:, 5].mean()) - 9.8) < 1.0  # gravity on accel z
    reader = WindowReader(w, batch_size=10)
    sizes = []
    while (batch := reader.get_next()) is not None:
        sizes.append(batch["imu"].shape[0])
    assert sizes == [10] * 6 + [4]
    reader.rewind()
    assert reader.get_next()["imu"].shape == (10, 6, 200)


def test_greedy_exclusion_meets_the_criterion(setup):
    calls = []

    def ate_fn(path):  # float: 1.0; each quantized conv costs 1 %: the criterion (<= +5 %) needs exclusions
        calls.append(Path(path).name)
        return 1.0 + 0.01 * _quantized_convs(path)

    start = _quantized_convs(
        quantize_qdq(
            pre_process(setup["onnx"], setup["work"] / "pre0.onnx"),
            setup["work"] / "plain.onnx",
            setup["windows"],
            activation_type="QUInt8",
            method="MinMax",
        )
    )
    assert start > 5
    out = setup["work"] / "int8.onnx"
    report = quantize_int8(setup["onnx"], out, setup["windows"], ate_fn=ate_fn, workdir=setup["work"] / "a",
                           metadata=setup["meta"], latency_runs=15, max_excluded=None)
    assert report["criterion"] == {
        "ate_change_pct_max": 5.0,
        "two_sided": True,
        "tensor_ceiling_fraction": 0.8,
        "met": True,
    }
    assert report["int8_ate"] <= 1.05 and _quantized_convs(out) <= 5
    assert report["excluded_nodes"] and report["exclusion_steps"][-1]["excluded"] == len(report["excluded_nodes"])
    assert [s["excluded"] for s in report["exclusion_steps"]] == sorted(
        s["excluded"] for s in report["exclusion_steps"]
    )
    pre_nodes = {n.name for n in onnx.load(str(setup["work"] / "a" / "pre.onnx")).graph.node}
    assert set(report["excluded_nodes"]) <= pre_nodes
    assert report["excluded_nodes"] == [r["node"] for r in report["per_layer_errors"]][:len(report["excluded_nodes"])] \
        or len(report["excluded_nodes"]) > 10
    scores = [r["score_db"] for r in report["per_layer_errors"]]
    assert 0 < len(scores) <= 10 and scores == sorted(scores)
    assert [m["method"] for m in report["methods"]] == ["MinMax", "Entropy", "Percentile"]
    assert report["activation_type"] == "QUInt8" and set(report["latency_ms"]) == {"fp32", "QUInt8"}
    assert read_metadata(onnx.load(str(out)))["tinyio.precision"] == "int8"
    x, y = load_reference(setup["out"])
    assert np.abs(onnxruntime_runner(out)(x) - y).max() < 0.05


def test_unreachable_criterion_writes_nothing(setup):
    out = setup["work"] / "never.onnx"
    report = quantize_int8(
        setup["onnx"],
        out,
        setup["windows"],
        ate_fn=lambda p: 1.0 if Path(p) == setup["onnx"] else 2.0,
        workdir=setup["work"] / "b",
        metadata=setup["meta"],
        latency_runs=6,
        max_excluded=3,
        activation_types=("QUInt8",),
        methods=("MinMax",),
    )
    assert report["criterion"]["met"] is False and not out.exists()
    assert [s["excluded"] for s in report["exclusion_steps"]] == [1, 2, 3]
    assert report["ate_change_pct"] == pytest.approx(100.0)


def test_per_layer_errors(setup):
    pre = pre_process(setup["onnx"], setup["work"] / "pre1.onnx")
    qdq = quantize_qdq(pre, setup["work"] / "q1.onnx", setup["windows"], activation_type="QUInt8", method="MinMax")
    rows = per_layer_errors(pre, qdq, setup["windows"][:8])
    assert rows and {"node", "op", "score_db", "activation_sqnr_db", "weight_sqnr_db", "output_xmodel_sqnr_db"} <= set(
        rows[0]
    )
    assert any(r["op"] == "Conv" and r["weight_sqnr_db"] for r in rows)
    assert all(r["score_db"] == min([*r["activation_sqnr_db"].values(), *r["weight_sqnr_db"].values()]) for r in rows)
    assert not any(r["node"].startswith("channel_mean_matmul") for r in rows)  # deliberately float
    assert not any(k.endswith(".bias") for r in rows for k in r["weight_sqnr_db"])  # int32 bias: not scored


def _sqnr(x, y):
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    return 20 * np.log10(np.linalg.norm(x) / np.linalg.norm(x - y))


def _run_with_outputs(path, names, x):
    import onnxruntime as ort

    model = onnx.load(str(path))
    present = {o.name for o in model.graph.output}
    model.graph.output.extend(onnx.helper.make_tensor_value_info(n, onnx.TensorProto.FLOAT, None)
                              for n in names if n not in present)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    return dict(zip(names, sess.run(names, {sess.get_inputs()[0].name: x})))


def test_per_layer_errors_match_an_independent_computation(setup):
    """The scores against float-vs-QDQ intermediate tensors computed here by other means (ORT's own
    QuantizeLinear/DequantizeLinear, a per-channel loop): qdq_loss_debug scored a Conv reading a ReLU
    output ~0 dB, because the quantizer removes that Relu and its pre-QDQ tensor is the pre-ReLU one."""
    import onnxruntime as ort
    from onnx import helper, numpy_helper

    pre = pre_process(setup["onnx"], setup["work"] / "pre2.onnx")
    qdq = quantize_qdq(pre, setup["work"] / "q2.onnx", setup["windows"], activation_type="QUInt8", method="MinMax")
    x = setup["windows"][:16]
    rows = {r["node"]: r for r in per_layer_errors(pre, qdq, x)}
    fmodel, qmodel = onnx.load(str(pre)), onnx.load(str(qdq))
    f_producer = {o: n for n in fmodel.graph.node for o in n.output}
    qinit = {i.name: numpy_helper.to_array(i) for i in qmodel.graph.initializer}
    finit = {i.name: numpy_helper.to_array(i) for i in fmodel.graph.initializer}
    quant_of = {n.input[0]: n for n in qmodel.graph.node if n.op_type == "QuantizeLinear"}
    # a quantized Conv reading a ReLU output of the float model (the case qdq_loss_debug got wrong)
    # (with random weights some ReLU outputs, e.g. of a 1-channel DPAA fc1, are all zero: take a live one)
    candidates = [n for n in fmodel.graph.node if n.op_type == "Conv" and n.name in rows and n.input[0] in quant_of
                  and f_producer.get(n.input[0]) is not None and f_producer[n.input[0]].op_type == "Relu"]
    live = _run_with_outputs(pre, [n.input[0] for n in candidates], x)
    conv = next(n for n in candidates if np.abs(live[n.input[0]]).max() > 0)
    act, weight = conv.input[0], conv.input[1]
    row = rows[conv.name]

    # activation: the float tensor through ORT's own Q/DQ with the int8 model's scale and zero point
    q = quant_of[act]
    qdq_graph = helper.make_graph(
        [
            helper.make_node("QuantizeLinear", ["x", "s", "z"], ["q"]),
            helper.make_node("DequantizeLinear", ["q", "s", "z"], ["y"]),
        ],
        "qdq",
        [helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, None)],
        [helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, None)],
        [numpy_helper.from_array(qinit[q.input[1]], "s"), numpy_helper.from_array(qinit[q.input[2]], "z")],
    )
    qdq_model = helper.make_model(qdq_graph, opset_imports=[helper.make_opsetid("", 18)])
    a = _run_with_outputs(pre, [act], x)[act]
    assert a.min() >= 0 and np.abs(a).max() > 0
    y = ort.InferenceSession(qdq_model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, {"x": a})[0]
    assert row["activation_sqnr_db"][act] == pytest.approx(_sqnr(a, y), abs=0.5)
    assert row["activation_sqnr_db"][act] > 20  # 8-bit MinMax on its own calibration data: ~40 dB

    # weight: per-output-channel dequantization, channel by channel
    dq = next(n for n in qmodel.graph.node if n.op_type == "DequantizeLinear" and n.input[0] == weight + "_quantized")
    w_q, scale, zp = qinit[dq.input[0]], qinit[dq.input[1]], qinit[dq.input[2]]
    assert next(att.i for att in dq.attribute if att.name == "axis") == 0 and scale.shape == (w_q.shape[0],)
    w = np.stack([(w_q[c].astype(np.float64) - zp[c]) * scale[c] for c in range(w_q.shape[0])])
    assert row["weight_sqnr_db"][weight] == pytest.approx(_sqnr(finit[weight], w), abs=0.5)
    assert row["weight_sqnr_db"][weight] > 20
    assert row["score_db"] > 10

    # accumulated error at the model output (the final Gemm): float vs int8 velocity, plain runs
    head = next(r for r in rows.values() if r["op"] == "Gemm" and r["node"] ==
                next(n.name for n in fmodel.graph.node if n.output[0] == fmodel.graph.output[0].name))
    out = fmodel.graph.output[0].name
    direct = _sqnr(_run_with_outputs(pre, [out], x)[out], _run_with_outputs(qdq, [out], x)[out])
    assert head["output_xmodel_sqnr_db"] == pytest.approx(direct, abs=0.5)


def test_default_ate_fn_matches_a_direct_computation(setup):
    from tinyio_runtime.metrics import ate, ronin_trajectory
    from tinyio_runtime.ronin import make_windows

    fn = default_ate_fn(setup["seqs"])
    value = fn(setup["onnx"])
    run = onnxruntime_runner(setup["onnx"])
    direct = []
    for seq in setup["seqs"]:
        x, _, starts = make_windows(seq, 200, 10)
        direct.append(ate(ronin_trajectory(seq.ts, starts, run(x), seq.gt_pos[0, :2]), seq.gt_pos[:, :2]))
    assert value == pytest.approx(float(np.mean(direct))) and value > 0
    assert "2 held-out sequences" in fn.description


def test_fp16(setup):
    out = setup["work"] / "fp16.onnx"
    report = convert_fp16(setup["onnx"], out, build_metadata(SMALL, "0" * 64, "fp16"))
    model = onnx.load(str(out))
    onnx.checker.check_model(model, full_check=True)
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert model.graph.output[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert any(i.data_type == onnx.TensorProto.FLOAT16 for i in model.graph.initializer)
    assert not any(i.data_type == onnx.TensorProto.FLOAT and len(i.dims) > 1 for i in model.graph.initializer)
    assert report["opset"] == 18
    x, y = load_reference(setup["out"])
    assert np.abs(onnxruntime_runner(out)(x) - y).max() <= 1e-2


def test_layer_groups_follow_the_models_blocks(setup):
    groups = layer_groups(onnx.load(str(setup["onnx"])))
    names = [g for g, _ in groups]
    assert names[0] == "stem" and names[-1].startswith("head")
    assert any(g.startswith("stages.0.") for g in names) and len(names) == len(set(names))  # contiguous, in order
    nodes = [n for _, ns in groups for n in ns]
    assert nodes == [n.name for n in onnx.load(str(setup["onnx"])).graph.node]  # every node once, in graph order


def _float32_convs(path) -> int:
    model = onnx.load(str(path))
    weights = {i.name: i.data_type for i in model.graph.initializer}
    return sum(1 for n in model.graph.node if n.op_type == "Conv" and weights.get(n.input[1]) == onnx.TensorProto.FLOAT)


def test_fp16_search_keeps_leading_layers_in_float_until_the_bound_is_met(setup):
    x, y = load_reference(setup["out"])
    edge = np.zeros((0, 6, 200), np.float32)
    meta = build_metadata(SMALL, "0" * 64, "fp16")
    plain = setup["work"] / "fp16_plain.onnx"
    convert_fp16(setup["onnx"], plain, meta)
    plain_error = np.abs(onnxruntime_runner(plain)(x) - y).max()
    out = setup["work"] / "fp16_search.onnx"
    easy = search_fp16(
        setup["onnx"],
        out,
        meta,
        windows=x,
        reference=y,
        edge_windows=edge,
        edge_reference=edge[:, :2, 0],
        tolerance=1e-2,
    )
    assert easy["met"] and easy["float32_layers"] == [] and _float32_convs(out) == 0
    # a bound the all-fp16 file misses: the search keeps layers in float32, the first one first
    tight = float(plain_error) * 0.5
    hard = search_fp16(setup["onnx"], out, meta, windows=x, reference=y, edge_windows=edge,
                       edge_reference=edge[:, :2, 0], tolerance=tight)
    assert hard["trials"][0]["max_abs"] > 0.8 * tight and len(hard["trials"]) > 1
    if hard["float32_layers"]:
        assert hard["float32_layers"][0] == "stem" and _float32_convs(out) >= 1
    assert hard["met"] == (hard["max_abs"] <= 0.8 * tight)
    assert hard["within_bound"] == (hard["max_abs"] <= tight)
    assert np.abs(onnxruntime_runner(out)(x) - y).max() == pytest.approx(hard["max_abs"], rel=1e-6)


def test_the_raw_imu_input_is_never_quantized():
    """One uint8 scale for gyro (rad/s) and accel (m/s^2) wrecks the gyro: the input's readers (the Slices of
    the per-sensor stem) stay float, and each sensor's slice is quantized on its own, much finer for the gyro."""
    from onnx import numpy_helper

    *_, out, manifest = small_export()
    int8 = onnx.load(str(planar_int8_unexcluded()))
    views, raw = {"Unsqueeze", "Squeeze", "Reshape", "Flatten", "Identity"}, {"imu"}
    for node in int8.graph.node:  # the CPU graph form unsqueezes the input before the stem conv
        if node.op_type in views and node.input[0] in raw:
            raw.update(node.output)
    readers = [n for n in int8.graph.node if n.op_type not in views and raw & set(n.input)]
    assert len(readers) == 2 and all(n.op_type == "Slice" for n in readers)  # no QuantizeLinear on the raw input
    quant = next(a for a in manifest["artifacts"] if a["name"] == "int8")["quantization"]
    assert set(quant["always_float"]) == {n.name for n in readers}
    consts = {i.name: numpy_helper.to_array(i) for i in int8.graph.initializer}
    scales = []
    for reader in readers:  # gyro slice first (channels 0-2), then accel
        q = [n for n in int8.graph.node if n.op_type == "QuantizeLinear" and n.input[0] == reader.output[0]]
        assert len(q) == 1
        scales.append(float(consts[q[0].input[1]]))
    gyro_scale, accel_scale = scales if int(consts[readers[0].input[1]].ravel()[0]) == 0 else scales[::-1]
    assert gyro_scale < accel_scale / 3  # the simulated gyro spans a few rad/s, the accel gravity +- motion
    assert any(n.op_type == "QuantizeLinear" for n in int8.graph.node)  # the rest is quantized
