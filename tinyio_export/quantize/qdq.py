"""Static QDQ quantization with onnxruntime.quantization: pre-processing, the nodes kept float, one candidate."""
from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..onnx_file import CHANNEL_MEAN_PREFIX
from .calibrate import WindowReader

ACTIVATION_TYPES = ("QUInt8", "QInt8")
_SHAPE_ONLY_OPS = {"Unsqueeze", "Squeeze", "Reshape", "Flatten", "Identity"}
# the input fold's ops (export.input_fold: zero Pad, then x * 1/scale + shift by constants): still the raw input
_INPUT_PREP_OPS = {"Pad", "Mul", "Add", "Sub"}
METHODS = ("MinMax", "Entropy", "Percentile")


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
    The input is followed through shape-only ops (the CPU graph form unsqueezes it before the stem conv) and,
    in a folded form (`export.input_fold`), through the Pad and the constant Mul / Add that centre and scale it:
    those stay float (they see the raw values), and the conv behind them reads one centred, scaled tensor.
    In the int8 source form (`export.cpu_form`, per-sensor stem) the nodes reading the input are the
    Slices that cut it into gyro and accel: they stay float, so each slice gets its own scale and the two
    stem convs behind them are quantized.
    """
    import onnx

    graph = onnx.load(str(path)).graph
    constants = {i.name for i in graph.initializer} | {o for n in graph.node if n.op_type == "Constant"
                                                       for o in n.output}
    raw_input = {i.name for i in graph.input} - constants
    prepared: set[str] = set()  # the fold's outputs: float, read by a quantized conv
    prep: list[str] = []
    for node in graph.node:  # topological order: views of views are found in one pass
        reads = raw_input | prepared
        if node.op_type in _SHAPE_ONLY_OPS and node.input and node.input[0] in raw_input:
            raw_input.update(node.output)
        elif (node.op_type in _INPUT_PREP_OPS and reads & set(node.input)
              and all(t in constants or t in reads or not t for t in node.input)):
            prepared.update(node.output)
            prep.append(node.name)
    return [n.name for n in graph.node if (n.op_type == "MatMul" and n.name.startswith(CHANNEL_MEAN_PREFIX))
            or n.name in prep or (n.op_type not in _SHAPE_ONLY_OPS and raw_input & set(n.input))]


def quantize_qdq(pre_path: Path, out_path: Path, windows: np.ndarray, *, activation_type: str, method: str,
                 nodes_to_exclude: Sequence[str] = (), cache_dir: Path | None = None, batch_size: int = 16) -> Path:
    """One QDQ static quantization: per-channel QInt8 weights, `activation_type` activations, `method` calibration.

    Calibration ranges are cached per method in `cache_dir` (they do not depend on the activation type
    or on the excluded nodes), so the search re-quantizes without re-calibrating. The nodes in
    `nodes_to_exclude` keep float activations but get int8 weights (`weight_only`).
    """
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    from .weight_only import quantize_weights_only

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
    if nodes_to_exclude:
        model = onnx.load(str(out_path))
        if quantize_weights_only(model, nodes_to_exclude):
            onnx.save(model, str(out_path))
    return out_path
