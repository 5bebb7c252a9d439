"""int8 (ONNX Runtime static QDQ quantization) and fp16 versions of the exported ONNX model.

The package, by concern: `calibrate` (calibration windows), `ate` (the acceptance criterion), `latency`,
`qdq` (one static QDQ candidate), `sqnr` (per-layer error), `recipe` (int8 without a search), `search`
(the int8 search), `fp16`.

`recipe.quantize_int8_recipe` is int8 without a search (the folded graph, every node in int8 but the raw input's,
QUInt8 MinMax); the export does not use it yet: on the bundled checkpoint it misses the criterion (docs/export.md).
The export runs the search below. Nothing in it is chosen by timing, so every export of a checkpoint with the same
calibration and held-out data writes the same file (`deploy` and `export` alike).

The search, in order (`quantize_int8`):

1. `quant_pre_process` (shape inference + basic graph optimization) of the fp32 file.
2. Activation type: QUInt8 (ONNX Runtime's U8S8 fast path on x86-64 and ARM64; QInt8 weights per channel),
   fixed, not measured: a choice by timing wrote different files on a busy machine. Its latency beside the
   fp32 model (batch 1, one thread, interleaved rounds, median) goes into the manifest.
3. Calibration method: MinMax, Entropy and Percentile are each tried with that activation type; the one
   with the lowest ATE (the caller's `ate_fn(onnx_path) -> float`) is kept.
4. Per-layer error (`per_layer_errors`, float vs QDQ model run on the same windows): the SQNR of each
   quantized activation (its own QDQ error) and weight; a node's score is the worst (lowest) SQNR among
   its inputs.
5. While the int8 ATE is more than `tolerance_pct` % from the float model's (either way), or the per-window
   error is above the search's margin of the project's ceilings, the worst-scored nodes
   are kept in float (`nodes_to_exclude`), greedily, in growing steps (1, 2, 3, 4, 6, 8, 11, 16, ...).

RepVGG-style reparameterized convs are known to quantize badly (QARepVGG); step 5 is the remedy
short of quantization-aware training. With random weights the ATE is meaningless: tests pass a fake
`ate_fn`; `default_ate_fn` evaluates held-out RoNIN-layout sequences.

fp16 (`search_fp16`): onnxruntime.transformers.float16.convert_float_to_float16 with float32 I/O; when
the result misses the fp16 bound, the first layers are kept in float32, one more at a time, until it meets it.
"""
from __future__ import annotations

from .ate import AteFn, default_ate_fn
from .calibrate import WindowReader, calibration_windows
from .fp16 import FP16_SEARCH_MARGIN, convert_fp16, fp16_errors, layer_groups, search_fp16
from .latency import compare_latency
from .qdq import ACTIVATION_TYPES, METHODS, always_float_nodes, pre_process, quantize_qdq
from .recipe import INT8_RECIPE, quantize_int8_recipe
from .search import EXCLUSION_STEPS, INT8_SEARCH_MARGIN, quantize_int8
from .sqnr import per_layer_errors

__all__ = ["AteFn", "default_ate_fn", "WindowReader", "calibration_windows", "FP16_SEARCH_MARGIN", "convert_fp16",
           "fp16_errors", "layer_groups", "search_fp16", "compare_latency", "ACTIVATION_TYPES", "METHODS",
           "always_float_nodes", "pre_process", "quantize_qdq", "EXCLUSION_STEPS", "INT8_SEARCH_MARGIN",
           "quantize_int8", "per_layer_errors", "INT8_RECIPE", "quantize_int8_recipe"]
