"""The check every graph-form rewrite passes before it is exported: same numbers as the deploy model."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..onnx_file import ExportError


def checked_rewrite(deploy: nn.Module, rewritten: nn.Module, probe: np.ndarray, what: str, *, atol: float,
                    rtol: float = 0.0) -> float:
    """max |rewritten(x) - deploy(x)| on `probe`; an ExportError naming `what` when it exceeds
    `atol + rtol * max |deploy(x)|` (a rewrite moves weights, never numbers beyond float rounding)."""
    x = torch.from_numpy(np.ascontiguousarray(probe, dtype=np.float32))
    with torch.no_grad():
        reference = deploy(x)
        diff = float((rewritten(x) - reference).abs().max())
    if not diff <= atol + rtol * float(reference.abs().max()):  # `not <=`: a NaN fails too
        raise ExportError(f"the {what} changed the output by {diff:.3g}")
    return diff
