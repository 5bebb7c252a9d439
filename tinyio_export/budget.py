"""The paper's budget (models/<arch>/budget.toml) and the check of a profile against it."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from .paths import budget_file

METRICS = ("params", "flops", "peak_memory_mb")


class BudgetError(Exception):
    """An unreadable or incomplete budget file."""


@dataclass(frozen=True)
class Budget:
    arch: str
    source: str
    limits: dict[str, float]
    paper: dict[str, dict[str, float]] = field(default_factory=dict)  # form -> metric -> value
    path: Path | None = None


def load_budget(path: str | os.PathLike | None = None, *, arch: str = "tinyio") -> Budget:
    """Read a budget TOML; with no path, the bundled one of `arch`."""
    path = Path(path) if path is not None else budget_file(arch)
    try:
        data: dict[str, Any] = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise BudgetError(f"{path}: no such budget file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise BudgetError(f"{path}: not valid TOML ({exc})") from None
    limits = data.get("limits", {})
    missing = [m for m in METRICS if m not in limits]
    if missing:
        raise BudgetError(f"{path}: [limits] lacks {', '.join(missing)}")
    return Budget(
        arch=str(data.get("arch", arch)), source=str(data.get("source", "")),
        limits={m: float(limits[m]) for m in METRICS}, paper=dict(data.get("paper", {})), path=path,
    )


def check_budget(figures: dict[str, float], budget: Budget) -> dict[str, dict[str, Any]]:
    """Per metric: value, limit, ratio and whether it is within the limit."""
    out = {}
    for metric in METRICS:
        value, limit = float(figures[metric]), budget.limits[metric]
        out[metric] = {"value": value, "limit": limit, "ratio": value / limit, "ok": value <= limit}
    return out


def within_budget(checks: dict[str, dict[str, Any]]) -> bool:
    return all(check["ok"] for check in checks.values())


def paper_notes(arch: str) -> list[str]:
    """The footnotes a table beside the paper's figures needs (what its ratio columns can and cannot say)."""
    notes = []
    if arch == "tinyio":
        notes.append(
            "FLOPs: the paper's figures are mislabelled (docs/architecture.md): its train-form 26.194 M is what the "
            "deploy form counts, and its deploy 37.595 M fits no layout with its parameter counts, so a FLOPs ratio "
            "against them measures no gap; the deploy limit is the paper's 37.595 M as stated."
        )
    notes.append(
        "peak memory: ours is weights + the activation peak; the paper does not say how it measured its figure "
        "(about twice the weight bytes), so a ratio near 0.5 is expected (docs/profiling.md)."
    )
    return notes
