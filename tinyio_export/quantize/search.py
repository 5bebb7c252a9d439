"""The int8 search: activation type fixed (QUInt8), calibration method by ATE, then the worst layers kept in float
until the ATE and the per-window error are within the criterion (see the package's docstring)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tinyio_runtime.model import load_session, run_windows

from ..onnx_file import finish_onnx, opset_of
from ..util.errors import change_pct
from ..util.files import file_sha256
from ..verify_rules import int8_error_figures, project_bounds, typical_speed
from .ate import AteFn
from .latency import compare_latency
from .qdq import ACTIVATION_TYPES, METHODS, always_float_nodes, pre_process, quantize_qdq
from .sqnr import per_layer_errors, quantized_node_names

WEIGHT_OPS = ("Conv", "ConvTranspose", "MatMul", "Gemm")
EXCLUSION_STEPS = (1, 2, 3, 4, 6, 8, 11, 16, 22, 32, 45, 64, 90, 128)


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


INT8_SEARCH_MARGIN = 0.8  # the search aims below verify's tensor ceilings: verify measures on other windows


def int8_criterion(reference_path: Path, windows: np.ndarray, float_ate: float, tolerance_pct: float
                   ) -> tuple[Callable[[Path, float], bool], Callable[[Path], dict[str, float]]]:
    """(`meets(path, ate)`, `figures(path)`): `meets` is |ATE change| within `tolerance_pct` and the per-window output
    error on (up to 256 of) `windows` below `INT8_SEARCH_MARGIN` x the project's int8 ceilings (verify_rules), against
    the fp32 file; `figures` gives that per-window error's median, p90 and max (m/s)."""

    x = windows[np.linspace(0, len(windows) - 1, min(256, len(windows))).round().astype(int)]
    reference = np.asarray(run_windows(load_session(str(reference_path)), x), np.float64)
    ceilings = project_bounds("int8", typical_speed(reference))

    def figures(path: Path) -> dict[str, float]:
        return int8_error_figures(run_windows(load_session(str(path)), x), reference)

    def meets(path: Path, ate: float) -> bool:
        if not abs(change_pct(ate, float_ate)) <= tolerance_pct:
            return False
        found = figures(path)
        return all(found[k] <= INT8_SEARCH_MARGIN * ceilings[k] for k in ("p50_abs", "p90_abs"))

    return meets, figures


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

    say = log or (lambda message: None)
    workdir.mkdir(parents=True, exist_ok=True)
    ate_fn = _memoized_by_content(ate_fn)
    if len(windows) == 0:
        raise ValueError("no calibration windows")
    pre = pre_process(float_path, workdir / "pre.onnx")

    # 2. activation type: fixed, not the fastest measured. A choice by timing wrote another file on a busy machine
    # (deploy and export of one checkpoint must agree); QUInt8 is ONNX Runtime's U8S8, its fast path on x86-64 and
    # ARM64 CPUs. Its latency beside fp32 goes into the report.
    act_type = activation_types[0]
    candidates = {act_type: quantize_qdq(pre, workdir / f"int8-{act_type}-MinMax.onnx", windows,
                                         activation_type=act_type, method="MinMax", cache_dir=workdir)}
    reference_path = Path(reference_path) if reference_path is not None else float_path
    latency = compare_latency({"fp32": reference_path, **candidates}, runs=latency_runs,
                              window=windows.shape[2], channels=windows.shape[1])
    say(f"activation type {act_type} (fixed); latency: "
        + ", ".join(f"{k} {v['median_ms']:.2f} ms" for k, v in latency.items()))

    # 3. calibration method, by ATE: verify's rules are two-sided (a quantized file that moves the trajectory a
    # lot either way is not the same model), and bound the per-window tensor error, so the search meets both
    float_ate = float(ate_fn(reference_path))
    meets, _ = int8_criterion(reference_path, windows, float_ate, tolerance_pct)
    tried = []
    for method in methods:
        path = candidates[act_type] if method == "MinMax" else quantize_qdq(
            pre, workdir / f"int8-{act_type}-{method}.onnx", windows, activation_type=act_type, method=method,
            cache_dir=workdir)
        value = float(ate_fn(path))
        tried.append({"method": method, "ate": value, "ate_change_pct": change_pct(value, float_ate), "path": path,
                      "sha256": file_sha256(path)})
        same = [t["method"] for t in tried[:-1] if t["sha256"] == tried[-1]["sha256"]]
        if same:
            tried[-1]["note"] = f"the same quantized model as {same[0]} (identical calibration ranges)"
        say(f"{method}: ATE {value:.4f} m ({tried[-1]['ate_change_pct']:+.2f} %)")
    best = min(tried, key=lambda t: abs(t["ate"] - float_ate))
    method, current, current_ate = best["method"], best["path"], best["ate"]

    # 4. per-layer error of the best plain model
    debug_x = windows[np.linspace(0, len(windows) - 1, min(debug_windows, len(windows))).round().astype(int)]
    layers = per_layer_errors(pre, current, debug_x)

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
        steps.append({"excluded": count, "ate": current_ate, "ate_change_pct": change_pct(current_ate, float_ate)})
        say(f"{count} node(s) in float: ATE {current_ate:.4f} m ({steps[-1]['ate_change_pct']:+.2f} %)")
    met = meets(current, current_ate)
    model = onnx.load(str(current))
    quantized = quantized_node_names(model)
    int8_weight_ops = [n.name for n in model.graph.node if n.op_type in WEIGHT_OPS and n.name in quantized]
    if met and not int8_weight_ops:  # every conv kept in float: the file would be an fp32 model named int8
        met = False
    report: dict[str, Any] = {
        "format": "QDQ", "weight_type": "QInt8", "per_channel": True, "reduce_range": False,
        "activation_type": act_type,
        "activation_type_choice": (f"{act_type} activations, fixed (the first of {list(activation_types)}), "
                                   "not chosen by timing, so every export of a checkpoint writes the same file"),
        "latency_ms": {k: round(v["median_ms"], 4) for k, v in latency.items()},
        "latency": latency,
        "speedup_vs_fp32": {act_type: latency["fp32"]["median_ms"] / latency[act_type]["median_ms"]},
        "calibration_method": method,
        "calibration_windows": int(len(windows)),
        "methods": [{k: v for k, v in t.items() if k not in ("path", "sha256")} for t in tried],
        "float_ate": float_ate, "int8_ate": current_ate, "ate_change_pct": change_pct(current_ate, float_ate),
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
    if not int8_weight_ops:
        report["criterion"]["reason"] = "met only with every weight-bearing node in float: not an int8 model"
    if met:
        report["quantized_nodes"] = len(quantized)
        report["opset"] = opset_of(model)
        finish_onnx(model, out_path, metadata, opset=opset_of(model))
    return report
