"""How an export step fails: unusable input (exit 2) or a failed check (exit 1)."""
from __future__ import annotations

from typing import Any


class ExportInputError(ValueError):
    """Unusable input for an export (calibration or held-out data): exit code 2."""


class CheckFailed(RuntimeError):
    """An artifact failed its numeric check (or int8 its ATE criterion): exit code 1."""

    def __init__(self, message: str, **details: Any) -> None:
        super().__init__(message)
        self.details = details
