"""fp16: onnxruntime.transformers.float16 with float32 I/O, and the search that keeps leading layers in float32
when the all-fp16 file misses the bound."""
from __future__ import annotations

import logging
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..onnx_file import finish_onnx, opset_of, topological_sort
from ..util.runs import ort_session, run_onnx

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
        layer = next((layer_of(name) for name in node.input if name in weights and "." in name), None)
        if layer is not None and (not groups or groups[-1][0] != layer):
            groups.append((layer, leading if not groups else []))
        if groups:
            groups[-1][1].append(node.name)
        else:
            leading.append(node.name)
    return groups or [("graph", leading)]


def layer_of(weight_name: str) -> str:
    """The layer a weight belongs to: its name up to the last numeric part (`stages.1.0.rep.fused.weight` ->
    `stages.1.0`), else its first part (`stem.fused.weight` -> `stem`)."""
    parts = weight_name.split(".")
    numeric = [i for i, part in enumerate(parts[:-1]) if part.isdigit()]
    return ".".join(parts[:numeric[-1] + 1]) if numeric else parts[0]


def fp16_errors(path: Path, windows: np.ndarray, reference: np.ndarray, edge_windows: np.ndarray,
                edge_reference: np.ndarray) -> dict[str, float]:
    """max |dv| of the file on `windows`, and the largest |dv| / (1 + |v_ref|) on `edge_windows` (verify's rules)."""
    session = ort_session(Path(path))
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
