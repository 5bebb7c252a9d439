"""Helpers for a project's own test suite.

    from tinyio_export.testing import assert_parity

    def test_exported_artifacts_match_the_checkpoint():
        assert_parity("runs/best.pt", "artifacts/")
"""
from __future__ import annotations

import os
from typing import Any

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
