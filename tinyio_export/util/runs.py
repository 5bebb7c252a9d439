"""Running models on window arrays: the one ONNX Runtime session builder and the one batched torch run."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from tinyio_runtime.model import session_options


def ort_session(source: Any, threads: int = 1, *, optimize: bool = True) -> Any:
    """A CPU ONNX Runtime session on a file path or model bytes, with the runtime's options
    (`tinyio_runtime.model.session_options`: `threads` intra-op threads, sequential, quiet)."""
    source = str(source) if isinstance(source, Path) else source
    return ort.InferenceSession(source, sess_options=session_options(threads, optimize=optimize),
                                providers=["CPUExecutionProvider"])


def run_onnx(session: Any, x: np.ndarray) -> np.ndarray:
    """The session's first output on windows `x` (fed as contiguous float32)."""
    name = session.get_inputs()[0].name
    return np.asarray(session.run(None, {name: np.ascontiguousarray(x, dtype=np.float32)})[0])


def run_torch(model: Any, x: np.ndarray, *, batch: int = 256, dtype: Any = None, out_dim: int = 2) -> np.ndarray:
    """`model` on windows `x` in chunks of `batch`, without gradients; the input cast to `dtype` when given.

    Returns the outputs in the model's own precision (float32, or float64 for a double model); the chunk size is
    the caller's, as a conv's last bits can depend on it.
    """
    import torch  # here, not at the top: the ONNX-only users of this module (and `--help`) never load torch

    outs = []
    with torch.no_grad():
        for start in range(0, len(x), batch):
            chunk = torch.from_numpy(np.ascontiguousarray(x[start:start + batch]))
            outs.append(model(chunk if dtype is None else chunk.to(dtype)).numpy())
    return np.concatenate(outs) if outs else np.zeros((0, out_dim), np.float32)
