"""int8 (ONNX Runtime static QDQ quantization) and fp16 versions of the exported ONNX model.

int8, in order (`quantize_int8`):

1. `quant_pre_process` (shape inference + basic graph optimization) of the fp32 file.
2. Activation type by measurement: QUInt8 and QInt8 activations (QInt8 per-channel weights, MinMax)
   are both quantized and timed beside the fp32 model (batch 1, one thread, interleaved rounds,
   median); the faster one is kept. The figures go into the manifest.
3. Calibration method: MinMax, Entropy and Percentile are each tried with that activation type; the one
   with the lowest ATE (the caller's `ate_fn(onnx_path) -> float`) is kept.
4. Per-layer error (`per_layer_errors`, float vs QDQ model run on the same windows): the SQNR of each
   quantized activation (its own QDQ error) and weight; a node's score is the worst (lowest) SQNR among
   its inputs.
5. While the int8 ATE is more than `tolerance_pct` % above the float model's, the worst-scored nodes
   are kept in float (`nodes_to_exclude`), greedily, in growing steps (1, 2, 3, 4, 6, 8, 11, 16, ...).

RepVGG-style reparameterized convs are known to quantize badly (QARepVGG); step 5 is the remedy
short of quantization-aware training. With random weights the ATE is meaningless: tests pass a fake
`ate_fn`; `default_ate_fn` evaluates held-out RoNIN-layout sequences.

fp16 (`search_fp16`): onnxruntime.transformers.float16.convert_float_to_float16 with float32 I/O; when
the result misses the fp16 bound, the first layers are kept in float32, one more at a time, until it meets it.
"""
from __future__ import annotations

import contextlib
import io
import logging
import statistics
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
from onnxruntime.quantization import CalibrationDataReader

from .checkpoint import file_sha256

ACTIVATION_TYPES = ("QUInt8", "QInt8")
_SHAPE_ONLY_OPS = {"Unsqueeze", "Squeeze", "Reshape", "Flatten", "Identity"}
METHODS = ("MinMax", "Entropy", "Percentile")
EXCLUSION_STEPS = (1, 2, 3, 4, 6, 8, 11, 16, 22, 32, 45, 64, 90, 128)
AteFn = Callable[[Path], float]


# ------------------------------------------------------------------------------------ calibration data
def calibration_windows(sequences: Sequence[Any], window: int = 200, step: int = 10, max_windows: int = 512) -> np.ndarray:
    """RoNIN windows of the sequences (make_windows), evenly subsampled to at most `max_windows`; float32 (M, 6, window)."""
    from tinyio_runtime.ronin import make_windows

    parts = [make_windows(seq, window, step)[0] for seq in sequences]
    windows = np.concatenate(parts) if parts else np.zeros((0, 6, window), np.float32)
    if len(windows) > max_windows:
        windows = windows[np.linspace(0, len(windows) - 1, max_windows).round().astype(int)]
    return np.ascontiguousarray(windows, dtype=np.float32)


class WindowReader(CalibrationDataReader):
    """A CalibrationDataReader over a window array, in batches (rewindable)."""

    def __init__(self, windows: np.ndarray, batch_size: int = 16, input_name: str = "imu") -> None:
        self.windows, self.batch_size, self.input_name = windows, int(batch_size), input_name
        self._i = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self._i >= len(self.windows):
            return None
        chunk = self.windows[self._i:self._i + self.batch_size]
        self._i += self.batch_size
        return {self.input_name: np.ascontiguousarray(chunk, dtype=np.float32)}

    def rewind(self) -> None:
        self._i = 0


# ------------------------------------------------------------------------------------------- ATE
def default_ate_fn(sequences: Sequence[Any], window: int = 200, step: int = 10) -> AteFn:
    """ate_fn(onnx_path): mean ATE (m) over `sequences` of the file run on ONNX Runtime (1 thread).

    Windows by tinyio_runtime.ronin.make_windows(seq, window, step); positions by RoNIN's
    reconstruction (tinyio_runtime.metrics.ronin_trajectory from the first ground-truth position);
    ATE against the ground-truth xy (tinyio_runtime.metrics.ate).
    """
    from tinyio_runtime.metrics import ate, ronin_trajectory
    from tinyio_runtime.ronin import make_windows

    from .export.runners import onnxruntime_runner

    prepared = []
    for seq in sequences:
        x, _, starts = make_windows(seq, window, step)
        if len(starts) >= 2:
            prepared.append((seq, x, starts))
    if not prepared:
        raise ValueError("no held-out sequence is long enough for two windows")

    def ate_fn(onnx_path: Path) -> float:
        run = onnxruntime_runner(Path(onnx_path))
        values = []
        for seq, x, starts in prepared:
            pos = ronin_trajectory(seq.ts, starts, run(x), seq.gt_pos[0, :2])
            values.append(ate(pos, seq.gt_pos[:, :2]))
        return float(np.mean(values))

    ate_fn.description = (f"mean ATE over {len(prepared)} held-out sequences "  # type: ignore[attr-defined]
                          f"({', '.join(s.name for s, _, _ in prepared)}), window {window}, step {step}")
    return ate_fn


# ---------------------------------------------------------------------------------------- latency
def compare_latency(paths: Mapping[str, Path], runs: int = 300, window: int = 200, channels: int = 6,
                    rounds: int = 3, warmup: int = 10) -> dict[str, dict[str, float]]:
    """Batch-1, one-thread latency of each ONNX file, in interleaved rounds (fairer on a shared CPU); ms."""
    from .export.onnx import ort_session

    x = np.random.default_rng(0).normal(size=(1, channels, window)).astype(np.float32)
    sessions = {name: ort_session(Path(p), threads=1) for name, p in paths.items()}
    feeds = {name: {s.get_inputs()[0].name: x} for name, s in sessions.items()}
    for name, s in sessions.items():
        for _ in range(warmup):
            s.run(None, feeds[name])
    times: dict[str, list[float]] = {name: [] for name in sessions}
    per_round = max(1, runs // rounds)
    for _ in range(rounds):
        for name, s in sessions.items():
            feed = feeds[name]
            for _ in range(per_round):
                t0 = time.perf_counter()
                s.run(None, feed)
                times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: {"median_ms": statistics.median(t), "mean_ms": statistics.fmean(t),
                   "p90_ms": float(np.percentile(t, 90)), "runs": len(t)} for name, t in times.items()}


# ----------------------------------------------------------------------------------- quantization
@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """ONNX Runtime's quantization tools log (and warn) freely through the root logger: keep it quiet."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.CRITICAL + 1)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        root.setLevel(level)


def pre_process(float_path: Path, out_path: Path) -> Path:
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with _quiet():
        quant_pre_process(str(float_path), str(out_path), skip_symbolic_shape=True)
    return out_path


def always_float_nodes(path: Path) -> list[str]:
    """Nodes int8 never quantizes: those reading the graph input, and DPAA's channel means in MatMul form.

    The input holds gyro (rad/s, about +-0.5 when walking) and accel (m/s^2, gravity ~9.8) in one tensor:
    a per-tensor uint8 scale sized for the accelerometer leaves the gyroscope ~0.1 rad/s of resolution,
    and heading integrates that error (measured on the demo checkpoint over the held-out sequences: mean ATE
    +6.3 % with the stem conv quantized, +0.5 % with it in float, for 0.7 % of the MACs). The channel means
    are MatMuls with a constant 1/C row (export.onnx), kept float as the ReduceMean they replace was.
    The input is followed through shape-only ops (the CPU graph form unsqueezes it before the stem conv).
    In the int8 source form (`export.cpu_form`, per-sensor stem) the nodes reading the input are the
    Slices that cut it into gyro and accel: they stay float, so each slice gets its own scale and the two
    stem convs behind them are quantized.
    """
    import onnx

    from .export.onnx import CHANNEL_MEAN_PREFIX

    graph = onnx.load(str(path)).graph
    raw_input = {i.name for i in graph.input} - {i.name for i in graph.initializer}
    for node in graph.node:  # topological order: views of views are found in one pass
        if node.op_type in _SHAPE_ONLY_OPS and node.input and node.input[0] in raw_input:
            raw_input.update(node.output)
    return [n.name for n in graph.node if (n.op_type == "MatMul" and n.name.startswith(CHANNEL_MEAN_PREFIX))
            or (n.op_type not in _SHAPE_ONLY_OPS and raw_input & set(n.input))]


def quantize_qdq(pre_path: Path, out_path: Path, windows: np.ndarray, *, activation_type: str, method: str,
                 nodes_to_exclude: Sequence[str] = (), cache_dir: Path | None = None, batch_size: int = 16) -> Path:
    """One QDQ static quantization: per-channel QInt8 weights, `activation_type` activations, `method` calibration.

    Calibration ranges are cached per method in `cache_dir` (they do not depend on the activation type
    or on the excluded nodes), so the search re-quantizes without re-calibrating.
    """
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    cache = (Path(cache_dir) / f"calibration-{method}.json") if cache_dir is not None else None
    with _quiet():
        quantize_static(
            str(pre_path), str(out_path), calibration_data_reader=WindowReader(windows, batch_size),
            quant_format=QuantFormat.QDQ, per_channel=True, reduce_range=False,
            activation_type=QuantType[activation_type], weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod[method],
            nodes_to_exclude=[*nodes_to_exclude, *always_float_nodes(pre_path)] or None,
            calibration_cache_path=cache,
        )
    return out_path


def per_layer_errors(float_path: Path, qdq_path: Path, windows: np.ndarray, workdir: Path,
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
    `workdir` is unused (kept for the call signature).
    """
    import onnx
    from onnx import numpy_helper

    from .export.onnx import CHANNEL_MEAN_PREFIX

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
    fs, qs = _plain_session(f_run), _plain_session(q_run)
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


def _plain_session(model_bytes: bytes) -> Any:
    """One-thread session without graph optimizations: the QDQ pairs run as written (simulated int8)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads, so.log_severity_level = 1, 1, 3
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    return ort.InferenceSession(model_bytes, sess_options=so, providers=["CPUExecutionProvider"])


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


def _sqnr_db(reference: Any, test: Any) -> float | None:
    """SQNR (dB) of `test` against `reference`, 20 log10 |x| / |x - y|; None when `reference` is zero."""
    x = np.asarray(reference, np.float64).ravel()
    y = np.asarray(test, np.float64).ravel()
    return _sqnr_from_energies(float(x @ x), float((x - y) @ (x - y)))


def _quantized_node_names(qdq_model: Any) -> set[str]:
    """Names of the nodes of a QDQ model that read at least one DequantizeLinear output."""
    dq_outputs = {o for n in qdq_model.graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    return {n.name for n in qdq_model.graph.node
            if n.op_type not in ("QuantizeLinear", "DequantizeLinear") and any(i in dq_outputs for i in n.input)}


def _memoized_by_content(ate_fn: AteFn) -> AteFn:
    """ate_fn that evaluates each distinct file content once (e.g. two methods giving the same model)."""
    seen: dict[str, float] = {}

    def wrapped(path: Path) -> float:
        key = file_sha256(path)
        if key not in seen:
            seen[key] = float(ate_fn(path))
        return seen[key]

    wrapped.description = getattr(ate_fn, "description", getattr(ate_fn, "__name__", "caller-supplied ate_fn"))  # type: ignore[attr-defined]
    return wrapped


def _change_pct(value: float, reference: float) -> float:
    return (value - reference) / reference * 100.0 if reference else (0.0 if value == reference else float("inf"))


INT8_SEARCH_MARGIN = 0.8  # the search aims below verify's tensor ceilings: verify measures on other windows


def _int8_criterion(reference_path: Path, windows: np.ndarray, float_ate: float,
                    tolerance_pct: float) -> Callable[[Path, float], bool]:
    """`meets(path, ate)`: |ATE change| within `tolerance_pct` and the per-window output error on (up to 256 of)
    `windows` below `INT8_SEARCH_MARGIN` x the project's int8 ceilings (verify_rules), against the fp32 file."""
    from tinyio_runtime.model import load_session, run_windows

    from .verify_rules import int8_error_figures, project_bounds, typical_speed

    x = windows[np.linspace(0, len(windows) - 1, min(256, len(windows))).round().astype(int)]
    reference = np.asarray(run_windows(load_session(str(reference_path)), x), np.float64)
    ceilings = project_bounds("int8", typical_speed(reference))

    def meets(path: Path, ate: float) -> bool:
        if not abs(_change_pct(ate, float_ate)) <= tolerance_pct:
            return False
        figures = int8_error_figures(run_windows(load_session(str(path)), x), reference)
        return all(figures[k] <= INT8_SEARCH_MARGIN * ceilings[k] for k in ("p50_abs", "p90_abs"))

    return meets


def quantize_int8(float_path: Path, out_path: Path, windows: np.ndarray, *, ate_fn: AteFn, workdir: Path,
                  metadata: Mapping[str, str], activation_types: Sequence[str] = ACTIVATION_TYPES,
                  methods: Sequence[str] = METHODS, tolerance_pct: float = 5.0, max_excluded: int | None = 64,
                  latency_runs: int = 300, debug_windows: int = 32, reference_path: Path | None = None,
                  log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The int8 search (module docstring); writes `out_path` only when the ATE criterion is met.

    `float_path` is the graph that gets quantized; `reference_path` (default: the same file) the fp32
    file the int8 one stands beside, whose latency and ATE are the baselines (the export quantizes the
    planar CPU form and ships the other one as fp32). Returns the manifest's `quantization` report;
    `criterion.met` says whether `out_path` was written.
    """
    import onnx

    from .export.onnx import finish_onnx, opset_of

    say = log or (lambda message: None)
    workdir.mkdir(parents=True, exist_ok=True)
    ate_fn = _memoized_by_content(ate_fn)
    if len(windows) == 0:
        raise ValueError("no calibration windows")
    pre = pre_process(float_path, workdir / "pre.onnx")

    # 2. activation type, by latency
    candidates = {}
    for act in activation_types:
        candidates[act] = quantize_qdq(pre, workdir / f"int8-{act}-MinMax.onnx", windows, activation_type=act,
                                       method="MinMax", cache_dir=workdir)
    reference_path = Path(reference_path) if reference_path is not None else float_path
    latency = compare_latency({"fp32": reference_path, **candidates}, runs=latency_runs,
                              window=windows.shape[2], channels=windows.shape[1])
    act_type = min(activation_types, key=lambda a: latency[a]["median_ms"])
    say(f"activation type {act_type}: " + ", ".join(f"{k} {v['median_ms']:.2f} ms" for k, v in latency.items()))

    # 3. calibration method, by ATE: verify's rules are two-sided (a quantized file that moves the trajectory a
    # lot either way is not the same model), and bound the per-window tensor error, so the search meets both
    float_ate = float(ate_fn(reference_path))
    meets = _int8_criterion(reference_path, windows, float_ate, tolerance_pct)
    tried = []
    for method in methods:
        path = candidates[act_type] if method == "MinMax" else quantize_qdq(
            pre, workdir / f"int8-{act_type}-{method}.onnx", windows, activation_type=act_type, method=method,
            cache_dir=workdir)
        value = float(ate_fn(path))
        tried.append({"method": method, "ate": value, "ate_change_pct": _change_pct(value, float_ate), "path": path,
                      "sha256": file_sha256(path)})
        same = [t["method"] for t in tried[:-1] if t["sha256"] == tried[-1]["sha256"]]
        if same:
            tried[-1]["note"] = f"the same quantized model as {same[0]} (identical calibration ranges)"
        say(f"{method}: ATE {value:.4f} m ({tried[-1]['ate_change_pct']:+.2f} %)")
    best = min(tried, key=lambda t: abs(t["ate"] - float_ate))
    method, current, current_ate = best["method"], best["path"], best["ate"]

    # 4. per-layer error of the best plain model
    debug_x = windows[np.linspace(0, len(windows) - 1, min(debug_windows, len(windows))).round().astype(int)]
    layers = per_layer_errors(pre, current, debug_x, workdir)

    # 5. greedy exclusion
    excluded: list[str] = []
    steps = []
    ranking = [row["node"] for row in layers]
    cap = len(ranking) if max_excluded is None else min(len(ranking), int(max_excluded))
    for count in [c for c in EXCLUSION_STEPS if c <= cap] + ([cap] if cap not in EXCLUSION_STEPS else []):
        if meets(current, current_ate):
            break
        excluded = ranking[:count]
        current = quantize_qdq(pre, workdir / f"int8-exclude-{count}.onnx", windows, activation_type=act_type,
                               method=method, nodes_to_exclude=excluded, cache_dir=workdir)
        current_ate = float(ate_fn(current))
        steps.append({"excluded": count, "ate": current_ate, "ate_change_pct": _change_pct(current_ate, float_ate)})
        say(f"{count} node(s) in float: ATE {current_ate:.4f} m ({steps[-1]['ate_change_pct']:+.2f} %)")
    met = meets(current, current_ate)
    report: dict[str, Any] = {
        "format": "QDQ", "weight_type": "QInt8", "per_channel": True, "reduce_range": False,
        "activation_type": act_type,
        "activation_type_choice": (f"{act_type} activations measured fastest here (batch 1, 1 thread, "
                                   f"{latency[act_type]['runs']} runs, median)"),
        "latency_ms": {k: round(v["median_ms"], 4) for k, v in latency.items()},
        "latency": latency,
        "speedup_vs_fp32": {a: latency["fp32"]["median_ms"] / latency[a]["median_ms"] for a in activation_types},
        "calibration_method": method,
        "calibration_windows": int(len(windows)),
        "methods": [{k: v for k, v in t.items() if k not in ("path", "sha256")} for t in tried],
        "float_ate": float_ate, "int8_ate": current_ate, "ate_change_pct": _change_pct(current_ate, float_ate),
        "ate_description": getattr(ate_fn, "description", getattr(ate_fn, "__name__", "caller-supplied ate_fn")),
        "criterion": {"ate_change_pct_max": tolerance_pct, "two_sided": True,
                      "tensor_ceiling_fraction": INT8_SEARCH_MARGIN, "met": met},
        "excluded_nodes": excluded, "exclusion_steps": steps,
        "always_float": always_float_nodes(pre),
        "always_float_reason": ("nodes reading the raw IMU input (one uint8 scale cannot serve gyro rad/s and "
                                "accel m/s^2; in the per-sensor stem form these are the Slices, and each "
                                "sensor's conv is quantized on its own scale) and DPAA's channel-mean MatMuls"),
        "per_layer_errors": layers[:10], "per_layer_error_metric": (
            "SQNR in dB (20 log10 |x| / |x - y|, per_layer_errors), lower is worse; "
            f"measured on {len(debug_x)} calibration windows, before any exclusion"),
        "quantized_nodes": None,
    }
    if met:
        model = onnx.load(str(current))
        report["quantized_nodes"] = len(_quantized_node_names(model))
        report["opset"] = opset_of(model)
        finish_onnx(model, out_path, metadata, opset=opset_of(model))
    return report


# ---------------------------------------------------------------------------------------------- fp16
FP16_SEARCH_MARGIN = 0.8  # the search keeps this share of the bound free for windows it did not see
FP16_MAX_FLOAT_LAYERS = 8  # beyond this the file would be fp16 in name only
FP16_EDGE_MARGIN = 0.9  # the edge-case windows are fixed (verify runs the same ones): a thinner margin


def convert_fp16(float_path: Path, out_path: Path, metadata: Mapping[str, str],
                 keep_float: Sequence[str] = ()) -> dict[str, Any]:
    """float16 weights and compute, float32 `imu`/`velocity` (Cast nodes at the edges); written atomically.

    `keep_float`: names of nodes left in float32 (Casts around them), as `search_fp16` picks them.
    """
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    from .export.onnx import finish_onnx, opset_of, topological_sort

    messages: list[str] = []

    class _Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            line = " ".join(record.getMessage().split())[:300]
            if line not in messages:
                messages.append(line)

    handler = _Collect(logging.WARNING)
    logger = logging.getLogger("onnxruntime.transformers.float16")
    logger.addHandler(handler)
    propagate, logger.propagate = logger.propagate, False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model = convert_float_to_float16(onnx.load(str(float_path)), keep_io_types=True,
                                             node_block_list=list(keep_float) or None)
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate
    messages += [" ".join(str(w.message).split())[:300] for w in caught]
    topological_sort(model.graph)  # the converter appends its Cast nodes at the end
    finish_onnx(model, out_path, metadata, opset=opset_of(model))
    return {"converter": "onnxruntime.transformers.float16.convert_float_to_float16(keep_io_types=True)",
            "opset": opset_of(model), "kept_float_nodes": len(keep_float), "warnings": messages[:20]}


def layer_groups(model: Any) -> list[tuple[str, list[str]]]:
    """The graph's nodes in order, grouped by the layer whose weights they read.

    A layer is the weight name up to its last numeric part (`stages.1.0.rep.fused.weight` -> `stages.1.0`,
    `stem.fused.weight` -> `stem`); nodes that read no weight join the layer before them (the first layer
    for those before any weight). Exporters keep the
    torch parameter names on the initializers, so the groups are the model's blocks, whatever the model.
    """
    weights = {t.name for t in model.graph.initializer}
    groups: list[tuple[str, list[str]]] = []
    leading: list[str] = []  # nodes before the first weight (views of the input) join the first layer
    for node in model.graph.node:
        layer = next((_layer_of(name) for name in node.input if name in weights and "." in name), None)
        if layer is not None and (not groups or groups[-1][0] != layer):
            groups.append((layer, leading if not groups else []))
        if groups:
            groups[-1][1].append(node.name)
        else:
            leading.append(node.name)
    return groups or [("graph", leading)]


def _layer_of(weight_name: str) -> str:
    parts = weight_name.split(".")
    numeric = [i for i, part in enumerate(parts[:-1]) if part.isdigit()]
    return ".".join(parts[:numeric[-1] + 1]) if numeric else parts[0]


def fp16_errors(path: Path, windows: np.ndarray, reference: np.ndarray, edge_windows: np.ndarray,
                edge_reference: np.ndarray) -> dict[str, float]:
    """max |dv| of the file on `windows`, and the largest |dv| / (1 + |v_ref|) on `edge_windows` (verify's rules)."""
    from .export.onnx import ort_session, run_onnx

    session = ort_session(str(path))
    real = float(np.abs(run_onnx(session, windows) - reference).max()) if len(windows) else 0.0
    edge = 0.0
    if len(edge_windows):
        edge = float((np.abs(run_onnx(session, edge_windows) - edge_reference) / (1.0 + np.abs(edge_reference))).max())
    return {"max_abs": real, "edge_max_scaled": edge}


def search_fp16(float_path: Path, out_path: Path, metadata: Mapping[str, str], *, windows: np.ndarray,
                reference: np.ndarray, edge_windows: np.ndarray, edge_reference: np.ndarray, tolerance: float,
                log: Callable[[str], None] = lambda _m: None) -> dict[str, Any]:
    """The fp16 file with the fewest leading layers kept in float32 that meets `tolerance` with a margin.

    Half precision costs a checkpoint with large or cancelling activations more than the bound allows
    (most often in the first layers, which see the raw IMU values). Candidates, in order: everything in fp16,
    then the first 1, 2, ... layers (`layer_groups`) in float32; the first whose max |dv| on `windows` is
    within FP16_SEARCH_MARGIN x `tolerance` and whose edge-case error is within FP16_EDGE_MARGIN x `tolerance`
    is written to `out_path`. When none is, the most accurate one is written, `met` is False and
    `within_bound` says whether it meets `tolerance` itself on these windows (without the margin).
    """
    import onnx

    groups = layer_groups(onnx.load(str(float_path), load_external_data=False))
    trials: list[dict[str, Any]] = []
    best: tuple[float, int] | None = None
    for k in range(len(groups)):
        kept = [name for _, names in groups[:k] for name in names]
        report = convert_fp16(float_path, out_path, metadata, keep_float=kept)
        errors = fp16_errors(out_path, windows, reference, edge_windows, edge_reference)
        met = (errors["max_abs"] <= FP16_SEARCH_MARGIN * tolerance
               and errors["edge_max_scaled"] <= FP16_EDGE_MARGIN * tolerance)
        trials.append({"float32_layers": [g for g, _ in groups[:k]], **errors, "met": met})
        log(f"fp16 with {k} leading layer(s) in float32: max |dv| {errors['max_abs']:.3g}, "
            f"edge {errors['edge_max_scaled']:.3g} scaled" + (" (kept)" if met else ""))
        if met:
            return {**report, "met": True, "within_bound": True, "float32_layers": trials[-1]["float32_layers"],
                    **errors, "trials": trials}
        score = max(errors["max_abs"] / FP16_SEARCH_MARGIN, errors["edge_max_scaled"] / FP16_EDGE_MARGIN)
        if best is None or score < best[0]:
            best = (score, k)
        if k >= FP16_MAX_FLOAT_LAYERS:
            break
    k = best[1] if best else 0
    kept = [name for _, names in groups[:k] for name in names]
    report = convert_fp16(float_path, out_path, metadata, keep_float=kept)
    within = trials[k]["max_abs"] <= tolerance and trials[k]["edge_max_scaled"] <= tolerance
    return {**report, "met": False, "within_bound": within, "float32_layers": [g for g, _ in groups[:k]],
            "max_abs": trials[k]["max_abs"], "edge_max_scaled": trials[k]["edge_max_scaled"], "trials": trials}
