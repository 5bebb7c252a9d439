"""Exit codes, the error kinds every command shares, and how an error is told in one line."""
from __future__ import annotations

import math

EXIT_OK, EXIT_CHECK_FAILED, EXIT_UNUSABLE = 0, 1, 2


class UsageError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


class ToolMissing(RuntimeError):
    """The tool a format needs is not installed: the format is skipped, and said why."""


def first_line(exc: BaseException, *, with_type: bool = True, limit: int = 300) -> str:
    """The first line of an error's message (at most `limit` characters), after its type name by default."""
    lines = str(exc).strip().splitlines()
    if not lines:
        return type(exc).__name__
    return f"{type(exc).__name__}: {lines[0][:limit]}" if with_type else lines[0][:limit]


def change_pct(value: float, reference: float) -> float:
    """100 x (value - reference) / reference; a non-finite value, or any change from a zero reference, is inf."""
    if not math.isfinite(value):
        return float("inf")
    if reference == 0:
        return 0.0 if value == 0 else float("inf")
    return 100.0 * (value - reference) / reference
