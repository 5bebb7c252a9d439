"""ExecuTorch program (`.pte`) with the XNNPACK delegate: optional, needs the `executorch` package.

When `import executorch` fails the format is skipped with `ToolMissing` (listed in the manifest's
`skipped`), never a crash. The program has a fixed batch of 1 (what an app runs per window).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .. import console
from ..util.errors import ToolMissing
from ..util.files import atomic_write
from .mobile import to_mobile
from .step import ExportOptions, FormatContext


def executorch_version() -> str:
    """The installed executorch version; raises ToolMissing when it cannot be imported."""
    try:
        with console.captured("importing executorch"):  # torchao's "Failed to load ... _C_mxfp8" and the like
            import executorch  # noqa: F401
    except Exception as exc:  # ImportError, or a broken install
        raise ToolMissing(
            f"executorch is not installed ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
            'install it with `pip install -c constraints.txt -e ".[executorch]"` to write the .pte'
        ) from None
    try:
        from importlib.metadata import version

        return version("executorch")
    except Exception:  # pragma: no cover
        return getattr(executorch, "__version__", "unknown")


def export_executorch(
    deploy: nn.Module, path: Path, probe: np.ndarray
) -> dict[str, Any]:  # pragma: no cover - needs executorch
    """torch.export -> to_edge_transform_and_lower(XnnpackPartitioner) -> to_executorch, written atomically.

    Lowered from the Conv2d form (`mobile.to_mobile`, same input contract): executorch 1.5.1's XNNPACK
    `Conv1dUnsqueezePass` fails on TinyIO's Conv1d graph, and XNNPACK runs 2-D convs natively anyway.
    """
    version = executorch_version()
    from executorch.backends.xnnpack.partition.xnnpack_partitioner import XnnpackPartitioner
    from executorch.exir import to_edge_transform_and_lower

    example = (torch.from_numpy(np.ascontiguousarray(probe[:1], dtype=np.float32)),)
    exported = torch.export.export(to_mobile(deploy).eval(), example)
    program = to_edge_transform_and_lower(exported, partitioner=[XnnpackPartitioner()]).to_executorch()
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(program.buffer))
    return {"exporter": f"executorch {version}", "delegate": "XnnpackPartitioner", "batch": 1,
            "lowered_from": "Conv2d form (export.mobile.to_mobile)"}


def write_executorch(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `executorch` format: the XNNPACK-delegated program of the 2-D graph (skipped when not installed)."""
    version = executorch_version()  # ToolMissing -> skipped
    with console.captured("executorch"):  # torch.export's FutureWarnings, XNNPACK's cpuinfo lines (fd 2)
        report = export_executorch(ctx.deploy, ctx.path("executorch"), ctx.ref_x)
        check, tol = ctx.fixed_check("executorch")
    return {"check": check, "tolerance": tol, "runtime_version": version, "executorch_export": report,
            "_detail": f"max diff {check['max_abs_diff']:.2g}"}
