"""int8 without a search: one fixed recipe on the folded graph, judged by the same criterion as the search.

The recipe (`INT8_RECIPE`): ONNX Runtime's static QDQ quantization of the graph whose first conv reads the input
centred and scaled per channel (`export.input_fold`, exact in real numbers), every node quantized but those
`qdq.always_float_nodes` names (the fold's own elementwise ops on the raw input, DPAA's channel means), weights
QInt8 per channel, activations QUInt8, one calibration method. With the input folded, one activation scale serves
gyro and accel alike, and the RepVGG convs keep per-channel weight scales; nothing is chosen by timing or by ATE,
so every export of a checkpoint with the same calibration windows writes the same file (`deploy` and `export`).
When the file misses the criterion, the caller falls back to the search (`search.quantize_int8`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..onnx_file import finish_onnx, opset_of
from ..util.errors import change_pct
from .ate import AteFn
from .latency import compare_latency
from .qdq import always_float_nodes, quantize_qdq
from .search import INT8_SEARCH_MARGIN, int8_criterion
from .sqnr import quantized_node_names

INT8_RECIPE = {"activation_type": "QUInt8", "method": "MinMax"}


def quantize_int8_recipe(pre_path: Path, out_path: Path, windows: np.ndarray, *, ate_fn: AteFn, workdir: Path,
                         reference_path: Path, metadata: Mapping[str, str], tolerance_pct: float,
                         latency_runs: int = 300, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Quantize `pre_path` (pre-processed, folded) with `INT8_RECIPE` on `windows`; write `out_path` when the
    criterion (|ATE change| <= `tolerance_pct` against `reference_path`, the per-window error under the search's
    margin of the project's ceilings) is met. Returns the manifest's `quantization` report (`criterion.met`)."""
    import onnx

    say = log or (lambda message: None)
    workdir.mkdir(parents=True, exist_ok=True)
    if len(windows) == 0:
        raise ValueError("no calibration windows")
    act, method = INT8_RECIPE["activation_type"], INT8_RECIPE["method"]
    candidate = quantize_qdq(pre_path, workdir / f"int8-recipe-{act}-{method}.onnx", windows, activation_type=act,
                             method=method)
    float_ate = float(ate_fn(reference_path))
    meets, figures_of = int8_criterion(reference_path, windows, float_ate, tolerance_pct)
    int8_ate = float(ate_fn(candidate))
    figures = figures_of(candidate)
    met = meets(candidate, int8_ate)
    say(f"{act} {method}, every node but the raw input's in int8: ATE {int8_ate:.4f} m "
        f"({change_pct(int8_ate, float_ate):+.2f} %), per-window p90 {figures['p90_abs']:.4f} m/s"
        + ("" if met else " (misses the criterion)"))
    latency = compare_latency({"fp32": reference_path, act: candidate}, runs=latency_runs,
                              window=windows.shape[2], channels=windows.shape[1])
    say(f"latency, batch 1: fp32 {latency['fp32']['median_ms']:.2f} ms, int8 {latency[act]['median_ms']:.2f} ms")
    model = onnx.load(str(candidate))
    report: dict[str, Any] = {
        "method": "recipe", "recipe": dict(INT8_RECIPE),
        "format": "QDQ", "weight_type": "QInt8", "per_channel": True, "reduce_range": False,
        "activation_type": act, "activation_type_choice": "fixed by the recipe (quantize.recipe), not by timing",
        "latency_ms": {k: round(v["median_ms"], 4) for k, v in latency.items()}, "latency": latency,
        "speedup_vs_fp32": {act: latency["fp32"]["median_ms"] / latency[act]["median_ms"]},
        "calibration_method": method, "calibration_windows": int(len(windows)),
        "float_ate": float_ate, "int8_ate": int8_ate, "ate_change_pct": change_pct(int8_ate, float_ate),
        "ate_description": getattr(ate_fn, "description", getattr(ate_fn, "__name__", "caller-supplied ate_fn")),
        "per_window_error": figures,
        "criterion": {"ate_change_pct_max": tolerance_pct, "two_sided": True,
                      "tensor_ceiling_fraction": INT8_SEARCH_MARGIN, "met": met},
        "excluded_nodes": [], "exclusion_steps": [], "always_float": always_float_nodes(pre_path),
        "always_float_reason": ("the input fold's Pad / Mul / Add (they read the raw IMU values; the conv behind "
                                "them reads the centred, scaled input) and DPAA's channel-mean MatMuls"),
        "quantized_nodes": len(quantized_node_names(model)),
    }
    if met:
        report["opset"] = opset_of(model)
        finish_onnx(model, out_path, metadata, opset=opset_of(model))
    return report
