"""What verify reports: one check, one artifact's checks, the budget, the whole report (JSON, JUnit, Markdown)."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._version import __version__
from ..writes import atomic_write_text
from .report import junit_xml, markdown, terminal


@dataclass
class Check:
    """One check of one thing: status is "passed", "failed" or "skipped"."""

    name: str
    status: str
    message: str
    details: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return self.status != "failed"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "message": self.message, "details": _plain(self.details),
                "seconds": round(self.seconds, 3)}


@dataclass
class ArtifactResult:
    """The checks of one manifest artifact (file, tensors, trajectories; or `export` when it never was made)."""

    name: str
    format: str
    precision: str
    runtime: str
    path: str
    size_bytes: int | None
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def status(self) -> str:
        if not self.passed:
            return "failed"
        return "skipped" if self.checks and all(c.status == "skipped" for c in self.checks) else "passed"

    @property
    def not_run(self) -> list[str]:
        """The checks that were skipped (not run, or not readable here): named, never counted as passed."""
        return [c.name for c in self.checks if c.status == "skipped"]

    def check(self, name: str) -> Check | None:
        return next((c for c in self.checks if c.name == name), None)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "format": self.format, "precision": self.precision, "runtime": self.runtime,
                "path": self.path, "size_bytes": self.size_bytes, "status": self.status, "passed": self.passed,
                "not_run": self.not_run, "checks": [c.to_dict() for c in self.checks]}


@dataclass
class BudgetResult:
    arch: str
    budget_file: str
    deploy_profile: dict[str, Any]
    checks: dict[str, dict[str, Any]]  # metric -> {value, limit, ratio, ok}

    @property
    def passed(self) -> bool:
        return all(c["ok"] for c in self.checks.values())

    def to_dict(self) -> dict[str, Any]:
        return {"arch": self.arch, "budget_file": self.budget_file, "passed": self.passed,
                "deploy_profile": _plain(self.deploy_profile), "checks": _plain(self.checks)}


@dataclass
class VerifyReport:
    """Everything `verify` found. `.passed` is the verdict; render with to_dict/to_junit/to_markdown/format_table."""

    checkpoint: dict[str, Any]
    artifact_dir: str
    manifest: dict[str, Any]
    source: Check
    reference: dict[str, Any]
    inputs: dict[str, Any]
    artifacts: list[ArtifactResult]
    budget: BudgetResult | None
    seconds: float = 0.0
    tinyio_export_version: str = __version__

    @property
    def passed(self) -> bool:
        return (
            self.source.passed and all(a.passed for a in self.artifacts) and (self.budget is None or self.budget.passed)
        )

    def warnings(self) -> list[str]:
        """One line per warning (a manifest tolerance ignored, unexpected files): 'where: what'."""
        return [f"{art.name} {c.name}: {w}" for art in self.artifacts for c in art.checks
                for w in c.details.get("warnings", []) or []]

    def not_run(self) -> list[str]:
        """One line per skipped check ('where: why'): what this run did not check (e.g. a Core ML package's
        prediction off macOS, a skipped format's export)."""
        return [f"{art.name} {c.name}: {c.message}" for art in self.artifacts for c in art.checks
                if c.status == "skipped"]

    def failures(self) -> list[str]:
        """One line per failed check: 'where: what'."""
        lines = [f"checkpoint: {self.source.message}"] if not self.source.passed else []
        for art in self.artifacts:
            lines += [f"{art.name} {c.name}: {c.message}" for c in art.checks if c.status == "failed"]
        if self.budget is not None:
            for metric, c in self.budget.checks.items():
                if not c["ok"]:
                    lines.append(
                        f"budget {metric}: {_fmt_metric(metric, c['value'])} > limit {_fmt_metric(metric, c['limit'])}"
                    )
        return lines

    def to_dict(self) -> dict[str, Any]:
        return {
            "passed": self.passed, "tinyio_export_version": self.tinyio_export_version,
            "checkpoint": _plain(self.checkpoint), "artifact_dir": self.artifact_dir, "manifest": _plain(self.manifest),
            "source": self.source.to_dict(), "reference": _plain(self.reference), "inputs": _plain(self.inputs),
            "artifacts": [a.to_dict() for a in self.artifacts],
            "budget": self.budget.to_dict() if self.budget is not None else None,
            "failures": self.failures(), "warnings": self.warnings(), "not_run": self.not_run(),
            "seconds": round(self.seconds, 3),
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    def to_junit(self, path: str | os.PathLike | None = None) -> str:
        """JUnit XML (one testcase per artifact per check, plus checkpoint and budget); written to `path` if given."""

        text = junit_xml(self)
        if path is not None:
            atomic_write_text(path, text)
        return text

    def to_markdown(self) -> str:
        return markdown(self)

    def format_table(self) -> str:
        return terminal(self)


def _fmt_metric(metric: str, value: float) -> str:
    return f"{value:.3f} MB" if metric == "peak_memory_mb" else f"{int(value):,}"


def _plain(obj: Any) -> Any:
    """JSON-safe copy (numpy scalars/arrays, paths, non-finite floats as strings)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj
