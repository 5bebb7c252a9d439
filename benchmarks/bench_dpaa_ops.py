"""The ONNX Runtime costs behind the CPU graph form's DPAA (docs/performance.md), measured op by op.

Each candidate is a tiny ONNX graph computing one piece of DPAA at TinyIO's stage sizes, timed in interleaved
rounds on one thread (median us per run, session overhead included, so compare rows, not absolutes):

* the attention mix x * (alpha w_c + beta w_t) as broadcast Mul/Add (the previous form) and as a K = 2
  MatMul [alpha w_c | 1] @ [1 ; beta w_t] (`StreamlinedDPAA`);
* the shared MLP's first layer on the [avg | max] pair as a 1x1 Conv1d on [B, C, 2] and as a Gemm on the
  [2B, C] rows.

    python benchmarks/bench_dpaa_ops.py [--rounds 7]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

ALPHA, BETA, HIDDEN = 0.4, 0.6, 6
SIZES = ((1, 192, 13), (64, 192, 13), (1, 48, 50), (64, 48, 50))  # (batch, channels, length): stage 3 and stage 1


def _model(nodes, inputs, initializers) -> bytes:
    graph = helper.make_graph(nodes, "g", inputs, [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
                              initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    return model.SerializeToString()


def mix_graphs(b: int, c: int, length: int) -> dict[str, bytes]:
    """x [B, C, L], w_c [B, 1, C], w_t [B, 1, L] -> x * (alpha w_c^T + beta w_t), two ways."""
    inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, [b, c, length]),
              helper.make_tensor_value_info("wc", TensorProto.FLOAT, [b, 1, c]),
              helper.make_tensor_value_info("wt", TensorProto.FLOAT, [b, 1, length])]
    consts = [numpy_helper.from_array(np.float32(ALPHA), "alpha"), numpy_helper.from_array(np.float32(BETA), "beta"),
              numpy_helper.from_array(np.float32(1.0), "one")]
    n = helper.make_node
    broadcast = [n("Transpose", ["wc"], ["wc_col"], perm=[0, 2, 1]), n("Mul", ["wc_col", "alpha"], ["a"]),
                 n("Mul", ["wt", "beta"], ["t"]), n("Add", ["a", "t"], ["s"]), n("Mul", ["x", "s"], ["y"])]
    pads_coeffs = numpy_helper.from_array(np.array([0, 0, 0, 0, 1, 0], np.int64), "pads_coeffs")  # after axis 1
    pads_mix = numpy_helper.from_array(np.array([0, 1, 0, 0, 0, 0], np.int64), "pads_mix")  # before axis 1
    matmul = [n("Mul", ["wc", "alpha"], ["a"]), n("Pad", ["a", "pads_coeffs", "one"], ["a1"]),
              n("Transpose", ["a1"], ["coeffs"], perm=[0, 2, 1]), n("Mul", ["wt", "beta"], ["t"]),
              n("Pad", ["t", "pads_mix", "one"], ["mix"]), n("MatMul", ["coeffs", "mix"], ["s"]),
              n("Mul", ["x", "s"], ["y"])]
    return {"mix: broadcast Mul/Add": _model(broadcast, inputs, consts),
            "mix: K=2 MatMul": _model(matmul, inputs, consts + [pads_coeffs, pads_mix])}


def mlp_graphs(b: int, c: int) -> dict[str, bytes]:
    """fc1 + ReLU on the [avg | max] pair: 1x1 Conv1d on [B, C, 2] vs Gemm on [2B, C]."""
    rng = np.random.default_rng(0)
    weight = rng.normal(size=(HIDDEN, c)).astype(np.float32)
    bias = numpy_helper.from_array(np.zeros(HIDDEN, np.float32), "b")
    n = helper.make_node
    conv = _model([n("Conv", ["p", "w"], ["h"], kernel_shape=[1]), n("Relu", ["h"], ["y"])],
                  [helper.make_tensor_value_info("p", TensorProto.FLOAT, [b, c, 2])],
                  [numpy_helper.from_array(weight[:, :, None], "w")])
    gemm = _model([n("Gemm", ["p", "w", "b"], ["h"], transB=1), n("Relu", ["h"], ["y"])],
                  [helper.make_tensor_value_info("p", TensorProto.FLOAT, [2 * b, c])],
                  [numpy_helper.from_array(weight, "w"), bias])
    return {"fc1: 1x1 Conv1d on [B, C, 2]": conv, "fc1: Gemm on [2B, C]": gemm}


def time_interleaved(sessions: dict[str, tuple[ort.InferenceSession, dict]], rounds: int, runs: int) -> dict:
    times: dict[str, list[float]] = {name: [] for name in sessions}
    for _ in range(rounds):
        for name, (session, feeds) in sessions.items():
            session.run(None, feeds)
            start = time.perf_counter()
            for _ in range(runs):
                session.run(None, feeds)
            times[name].append((time.perf_counter() - start) / runs * 1e6)
    return {name: float(np.median(t)) for name, t in times.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds (default 7)")
    args = parser.parse_args()
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.log_severity_level = 3
    rng = np.random.default_rng(0)
    print(f"onnxruntime {ort.__version__}, 1 thread, median us per run over {args.rounds} interleaved rounds")
    for b, c, length in SIZES:
        x = rng.normal(size=(b, c, length)).astype(np.float32)
        wc, wt = rng.random((b, 1, c)).astype(np.float32), rng.random((b, 1, length)).astype(np.float32)
        expected = x * (ALPHA * wc.transpose(0, 2, 1) + BETA * wt)
        pooled = rng.normal(size=(b, c, 2)).astype(np.float32)
        sessions = {}
        for name, proto in mix_graphs(b, c, length).items():
            sessions[name] = (ort.InferenceSession(proto, options, providers=["CPUExecutionProvider"]),
                              {"x": x, "wc": wc, "wt": wt})
            got = sessions[name][0].run(None, sessions[name][1])[0]
            assert np.allclose(got, expected, atol=1e-5), name  # both graphs compute the same mix
        for name, proto in mlp_graphs(b, c).items():
            feed = pooled if "Conv" in name else np.ascontiguousarray(pooled.transpose(0, 2, 1).reshape(2 * b, c))
            sessions[name] = (ort.InferenceSession(proto, options, providers=["CPUExecutionProvider"]), {"p": feed})
        medians = time_interleaved(sessions, args.rounds, 2000 if b == 1 else 300)
        print(f"\nbatch {b}, C = {c}, L = {length}")
        for name, us in medians.items():
            print(f"  {name:32s} {us:8.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
