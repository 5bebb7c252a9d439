"""Run an exported artifact in its own runtime: one callable per manifest entry (the verify step reuses these).

`load_runner(entry, directory)(x)` takes windows ``(N, 6, window)`` float32 and returns ``(N, 2)`` float32.
ONNX-family files (.onnx, .ort) run on an ONNX Runtime CPU session with one thread; TorchScript on
torch.jit.load; the lite-interpreter file on torch.jit.mobile; ExecuTorch on executorch.runtime; a Core ML
package (a directory) on coremltools' `MLModel.predict`, on macOS only (`cannot_run_here` says why not
elsewhere); LiteRT (`.tflite`) on ai_edge_litert's Interpreter with its default XNNPACK delegate, one thread.
Fixed-batch files are fed in chunks of their batch (the last chunk zero-padded).
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from .files import artifact_exists
from .mlpackage import can_predict
from .runs import ort_session

Runner = Callable[[np.ndarray], np.ndarray]
DYNAMIC_CHUNK = 256  # windows per call for dynamic-batch files (bounded memory)


def _as_windows(x: np.ndarray) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=np.float32)
    if x.ndim != 3:
        raise ValueError(f"windows must have shape (N, channels, window), got {x.shape}")
    return x


def _chunked(call: Callable[[np.ndarray], np.ndarray], batch: int | None) -> Runner:
    """Feed `call` in chunks: of exactly `batch` (zero-padded) for fixed-batch files, else up to DYNAMIC_CHUNK."""
    def run(x: np.ndarray) -> np.ndarray:
        x = _as_windows(x)
        n = x.shape[0]
        if n == 0:
            return np.zeros((0, 2), np.float32)
        size = batch or DYNAMIC_CHUNK
        outs = []
        for i in range(0, n, size):
            chunk = x[i:i + size]
            m = chunk.shape[0]
            if batch and m < batch:
                chunk = np.concatenate([chunk, np.zeros((batch - m, *x.shape[1:]), np.float32)])
            outs.append(np.asarray(call(chunk), dtype=np.float32).reshape(chunk.shape[0], -1)[:m])
        return np.concatenate(outs)

    return run


def onnxruntime_runner(path: Path, threads: int = 1) -> Runner:
    session = ort_session(Path(path), threads)
    inp = session.get_inputs()[0]
    batch = inp.shape[0] if isinstance(inp.shape[0], int) and inp.shape[0] > 0 else None
    out_name = session.get_outputs()[0].name
    runner = _chunked(lambda chunk: session.run([out_name], {inp.name: chunk})[0], batch)
    runner.session = session  # type: ignore[attr-defined]
    return runner


def _torch_call(module: Any) -> Callable[[np.ndarray], np.ndarray]:
    import torch

    def call(chunk: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return module(torch.from_numpy(chunk)).numpy()

    return call


def torchscript_runner(path: Path, batch: int | None = None) -> Runner:
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        module = torch.jit.load(str(path), map_location="cpu").eval()
    return _chunked(_torch_call(module), batch)


def lite_runner(path: Path, batch: int | None = None) -> Runner:
    from torch.jit.mobile import _load_for_lite_interpreter

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        module = _load_for_lite_interpreter(str(path))
    return _chunked(_torch_call(module), batch)


def executorch_runner(path: Path, batch: int | None = 1) -> Runner:  # pragma: no cover - needs executorch
    import torch
    from executorch.runtime import Runtime

    method = Runtime.get().load_program(str(path)).load_method("forward")

    def call(chunk: np.ndarray) -> np.ndarray:
        return method.execute([torch.from_numpy(chunk)])[0].numpy()

    return _chunked(call, batch or 1)


def coreml_runner(path: Path, batch: int | None = 1) -> Runner:
    """`MLModel.predict` on the CPU (CPU_ONLY: float32 ops stay float32, as the fp32 bound assumes); macOS only."""
    why = can_predict()
    if why is not None:
        raise RuntimeError(f"cannot run {Path(path).name} here: {why}")
    import coremltools as ct  # pragma: no cover - macOS

    model = ct.models.MLModel(str(path), compute_units=ct.ComputeUnit.CPU_ONLY)  # pragma: no cover
    input_name = model.get_spec().description.input[0].name  # pragma: no cover
    output_name = model.get_spec().description.output[0].name  # pragma: no cover

    def call(chunk: np.ndarray) -> np.ndarray:  # pragma: no cover - macOS
        return np.asarray(model.predict({input_name: chunk})[output_name])

    return _chunked(call, batch or 1)  # pragma: no cover


def cannot_run_here(runtime: str | None) -> str | None:
    """Why artifacts of `runtime` cannot run on this machine (Core ML off macOS), or None when they can."""
    return can_predict() if runtime == "coreml" else None


def litert_runner(path: Path, batch: int | None = 1) -> Runner:  # pragma: no cover - needs ai-edge-litert
    """A `.tflite` on LiteRT's Interpreter (default op resolver: XNNPACK on), one thread, fixed-batch chunks.

    A file whose input or output is quantized (int8 I/O) is fed and read through that tensor's scale and zero point.
    """
    from ai_edge_litert.interpreter import Interpreter

    interpreter = Interpreter(model_path=str(path), num_threads=1)
    interpreter.allocate_tensors()
    inp, out = interpreter.get_input_details()[0], interpreter.get_output_details()[0]
    fixed = int(inp["shape"][0]) if int(inp["shape"][0]) > 0 else None

    def call(chunk: np.ndarray) -> np.ndarray:
        scale, zero = inp["quantization"]
        if np.issubdtype(inp["dtype"], np.integer) and scale:
            info = np.iinfo(inp["dtype"])
            chunk = np.clip(np.round(chunk / scale) + zero, info.min, info.max).astype(inp["dtype"])
        interpreter.set_tensor(inp["index"], chunk)
        interpreter.invoke()
        y = interpreter.get_tensor(out["index"])
        o_scale, o_zero = out["quantization"]
        return (y.astype(np.float32) - o_zero) * o_scale if np.issubdtype(y.dtype, np.integer) and o_scale else y

    runner = _chunked(call, fixed or batch or 1)
    runner.interpreter = interpreter  # type: ignore[attr-defined]
    return runner


_RUNTIMES: dict[str, Callable[..., Runner]] = {
    "onnxruntime": lambda path, batch: onnxruntime_runner(path),
    "torch.jit": torchscript_runner,
    "torch.lite": lite_runner,
    "executorch": executorch_runner,
    "coreml": coreml_runner,
    "litert": litert_runner,
}


_BY_SUFFIX = {".onnx": "onnxruntime", ".ort": "onnxruntime", ".pt": "torch.jit", ".ptl": "torch.lite",
              ".pte": "executorch", ".mlpackage": "coreml", ".tflite": "litert"}


def file_runner(path: Path) -> Runner:
    """The runner of a model file by its suffix, at the batch the file takes (`.onnx` / `.ort`: ONNX Runtime, one
    thread; `.tflite`: LiteRT; ...): what a search's ATE criterion runs a candidate of any format with."""
    runtime = _BY_SUFFIX.get(Path(path).suffix.lower())
    if runtime is None:
        raise ValueError(f"{path}: no runtime runs {Path(path).suffix or 'files without a suffix'} files; "
                         f"known: {', '.join(_BY_SUFFIX)}")
    return _RUNTIMES[runtime](Path(path), None)


def load_runner(artifact_entry: Mapping[str, Any], directory: str | Path) -> Runner:
    """The callable that runs one manifest artifact (`path` is relative to `directory`) in its runtime."""
    runtime = artifact_entry.get("runtime")
    if runtime not in _RUNTIMES:
        raise ValueError(f"artifact {artifact_entry.get('name')!r}: unknown runtime {runtime!r}")
    path = Path(directory) / artifact_entry["path"]
    if not artifact_exists(path):
        raise FileNotFoundError(f"artifact {artifact_entry.get('name')!r}: no such file {path}")
    batch = artifact_entry.get("batch")
    return _RUNTIMES[runtime](path, batch if isinstance(batch, int) else None)
