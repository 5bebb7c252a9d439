"""TorchScript (`.pt`, torch.jit.load / libtorch) and lite-interpreter (`.ptl`, PyTorch Mobile) files.

Both are deprecated upstream (torch.jit in favour of torch.export, the lite interpreter in favour of
ExecuTorch) but are what many Android/iOS apps still load. `optimize_for_mobile` is not applied: it
needs an XNNPACK-enabled torch build, which the CPU wheel used here is not. The deprecation warnings
are caught and returned (recorded in the manifest), not printed.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from ..util.files import atomic_write
from .step import ExportOptions, FormatContext

EXTRA_FILE = "tinyio.json"  # the metadata, stored inside the archive (torch.jit.load(..., _extra_files=...))


def _warning_lines(caught: list) -> list[str]:
    lines: list[str] = []
    for w in caught:
        line = f"{w.category.__name__}: {' '.join(str(w.message).split())}"[:300]
        if line not in lines:
            lines.append(line)
    return lines


def trace(deploy: nn.Module, example: torch.Tensor) -> tuple[torch.jit.ScriptModule, list[str]]:
    """torch.jit.trace of the deploy model (frozen in eval mode); returns (module, warnings)."""
    with warnings.catch_warnings(record=True) as caught, torch.no_grad():
        warnings.simplefilter("always")
        traced = torch.jit.trace(deploy.eval(), example, check_trace=False)
    return traced, _warning_lines(caught)


def save_torchscript(traced: torch.jit.ScriptModule, path: Path, metadata: Mapping[str, str]) -> dict[str, Any]:
    """Write the TorchScript archive of a traced module (metadata as the extra file `tinyio.json`)."""
    extra = {EXTRA_FILE: json.dumps(dict(metadata), sort_keys=True)}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        atomic_write(path, lambda tmp: traced.save(str(tmp), _extra_files=extra))
    return {"method": "torch.jit.trace", "extra_files": [EXTRA_FILE], "deprecated": True,
            "warnings": _warning_lines(caught)}


def export_lite(traced: torch.jit.ScriptModule, path: Path, metadata: Mapping[str, str]) -> dict[str, Any]:
    """Write the lite-interpreter file (`_save_for_lite_interpreter` of the traced module)."""
    extra = {EXTRA_FILE: json.dumps(dict(metadata), sort_keys=True)}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        atomic_write(path, lambda tmp: traced._save_for_lite_interpreter(str(tmp), _extra_files=extra))
    return {"method": "torch.jit.trace + _save_for_lite_interpreter", "optimize_for_mobile": False,
            "extra_files": [EXTRA_FILE], "deprecated": True, "warnings": _warning_lines(caught)}


def read_extra_metadata(path: Path) -> dict[str, str]:
    """The metadata stored in a .pt archive."""
    extra = {EXTRA_FILE: ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    return json.loads(extra[EXTRA_FILE]) if extra[EXTRA_FILE] else {}


def example_input(probe: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(probe[:2], dtype=np.float32))


def write_torchscript(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `torchscript` format: the traced deploy model, saved with its metadata."""
    traced, trace_warnings = ctx.traced()
    report = save_torchscript(traced, ctx.path("torchscript"), ctx.meta["fp32"])
    report["warnings"] = trace_warnings + report["warnings"]
    check, tol = ctx.fixed_check("torchscript")
    return {"check": check, "tolerance": tol, "deprecated": "torch.jit (TorchScript) is deprecated upstream",
            "torchscript_export": report, "_detail": f"max diff {check['max_abs_diff']:.2g}"}


def write_lite(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `lite` format: the same trace for the lite interpreter."""
    report = export_lite(ctx.traced()[0], ctx.path("lite"), ctx.meta["fp32"])
    check, tol = ctx.fixed_check("lite")
    return {"check": check, "tolerance": tol,
            "deprecated": "the lite interpreter is deprecated upstream (ExecuTorch replaces it)",
            "lite_export": report, "_detail": f"max diff {check['max_abs_diff']:.2g}"}
