"""Helpers for a project's own test suite.

    from tinyio_export.testing import assert_parity

    def test_exported_artifacts_match_the_checkpoint():
        assert_parity("runs/best.pt", "artifacts/")
"""
from __future__ import annotations

import os
from typing import Any

from .checkpoint import Checkpoint, load_checkpoint
from .export.manifest import MANIFEST_NAME
from .export.onnx import export_onnx
from .onnx_file import build_metadata
from .util.files import file_sha256
from .verify import VerifyReport, verify


def assert_parity(ckpt: Any, artifacts: str | os.PathLike, *, data: Any = None, budget: Any = False,
                  **kwargs: Any) -> VerifyReport:
    """Run `verify` and raise AssertionError listing every failed check; return the report when all pass.

    Parity only by default: pass `budget=None` (the arch's budget.toml) or a TOML path to hold the deploy
    model to a budget too. Other keyword arguments go to `verify` (windows, trajectory_seconds, names, ...).
    """
    report = verify(ckpt, artifacts, data=data, budget=budget, **kwargs)
    if not report.passed:
        failures = report.failures()
        raise AssertionError(
            f"{len(failures)} parity check(s) failed for {report.artifact_dir} against {report.checkpoint['path']}:\n"
            + "\n".join(f"  - {line}" for line in failures)
        )
    return report


def swap_in_scaled_model(ckpt: Any, artifact_dir: str | os.PathLike, *, slot: str = "int8",
                         scale: float = 1.08) -> dict:
    """Put a *different* model into an export folder the way a careless or hostile edit would; returns its entry.

    The deploy model of `ckpt` with its last head Linear's weight multiplied by `scale` is exported as an
    fp32 ONNX file and copied over the `slot` artifact, and the manifest's sha256 and size_bytes are updated
    to match, so only the checks that look at the file's numbers and contents can tell. A gate that passes
    this is not a gate (the issue's "1.08 swap").
    """
    import json
    import tempfile
    from pathlib import Path

    import numpy as np
    import torch

    loaded = ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)
    deploy = loaded.deploy_model()
    last = [m for m in deploy.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(scale)
    directory = Path(artifact_dir)
    manifest = json.loads((directory / MANIFEST_NAME).read_text(encoding="utf-8"))
    entry = next(a for a in manifest["artifacts"] if a["name"] == slot)
    target = directory / entry["path"]
    probe = np.random.default_rng(0).normal(size=(8, deploy.config.in_channels, deploy.config.window))
    with tempfile.TemporaryDirectory() as work:
        export_onnx(deploy, target, build_metadata(deploy.config, loaded.sha256, "fp32"),
                    probe.astype(np.float32), Path(work))
    entry.update(sha256=file_sha256(target), size_bytes=target.stat().st_size)
    (directory / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2), encoding="utf-8")
    return entry
