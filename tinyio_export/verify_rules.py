"""verify's rules: they belong to the project, a manifest may only tighten them (docs/ci.md, "Tolerances").

Per precision, the project's bounds (`project_bounds`):

* fp32: max |dv| <= 1e-4 m/s on real windows, |dATE| <= 0.1 %;
* fp16: max |dv| <= 1e-2 m/s, |dATE| <= 1 %;
* int8: the per-window error e = max over the two components of |dv|, judged by its median, 90th percentile
  and maximum over the real windows, each at most a fraction of the typical speed s (the median |v_ref| of
  the same windows, at least 0.1 m/s): median <= 5 % of s (the int8 ATE allowance, as a speed error),
  p90 <= 10 % of s, max <= s (no window may be off by as much as the typical speed itself); and
  |dATE| <= 5 %, either way.

A manifest's `tolerance` entry (written by the export from what it measured on the file) can make a bound
tighter: int8's `max_abs`, `p50_abs`, `p90_abs` are 1.5 x the file's own error distribution at export.
A tolerance that is NaN, infinite, negative or not a number makes the manifest invalid (exit 2); one looser
than the project's rule is ignored, and the report says so.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from tinyio_runtime import rules
from tinyio_runtime.rules import INT8_SPEED_FRACTIONS, MIN_TYPICAL_SPEED, PRECISIONS  # noqa: F401 (re-exported)

# the numbers live in tinyio_runtime.rules: the torch-free port check caps a conformance kit's tolerances at them
GATED_KEYS = ("max_abs", "p50_abs", "p90_abs", "ate_change_pct")  # manifest tolerance keys verify reads
FIXED = {p: {"max_abs": rules.FIXED_MAX_ABS[p], "ate_change_pct": rules.ATE_CHANGE_PCT[p]} for p in rules.FIXED_MAX_ABS}
INT8_ATE_CHANGE_PCT = rules.ATE_CHANGE_PCT["int8"]
# The trajectory check's data: `TRAJECTORY_SECONDS` of the check sequences per artifact (verify's default), and
# `INT8_TRAJECTORY_FACTOR` x that for an int8 file. A faithful int8 file's per-window error is noise of about a
# tenth of the speed (docs/export.md); its ATE change on 180 s (four 45 s crops) swings with the crops (the
# bundled checkpoint's int8: +7.5 % on them, +1.8 % on the whole 720 s held-out split), so int8 is judged on
# four times the data, and the export's int8 criterion on the same crops (`export.int8`).
TRAJECTORY_SECONDS = 180.0
INT8_TRAJECTORY_FACTOR = 4


def trajectory_seconds_for(precision: str, seconds: float = TRAJECTORY_SECONDS) -> float:
    """Seconds of check data the trajectory check of a `precision` file runs on, given verify's `seconds`."""
    return seconds * (INT8_TRAJECTORY_FACTOR if precision == "int8" else 1)


def tolerance_problems(tolerance: Any) -> list[str]:
    """What makes a manifest's `tolerance` object unusable (a gated value that is not a finite number >= 0)."""
    if tolerance is None:
        return []
    if not isinstance(tolerance, Mapping):
        return [f"tolerance is a {type(tolerance).__name__}, not an object"]
    problems = []
    for key in GATED_KEYS:
        if key not in tolerance:
            continue
        value = tolerance[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            problems.append(f"tolerance.{key} is {value!r}, not a number")
        elif not math.isfinite(value) or value < 0:
            problems.append(f"tolerance.{key} is {value!r}: a tolerance must be a finite number >= 0")
    return problems


def typical_speed(reference: Any) -> float:
    """The median |v_ref| (m/s) of reference velocities (N, 2), floored at MIN_TYPICAL_SPEED."""
    return rules.typical_speed(reference)


def project_bounds(precision: str, speed: float | None = None) -> dict[str, float]:
    """The project's bounds for a precision; int8's tensor bounds need the typical speed `speed` (m/s)."""
    if precision in FIXED:
        return dict(FIXED[precision])
    if precision != "int8":
        raise ValueError(f"unknown precision {precision!r}")
    bounds = {"ate_change_pct": INT8_ATE_CHANGE_PCT}
    if speed is not None:
        bounds.update({key: fraction * speed for key, fraction in INT8_SPEED_FRACTIONS.items()})
    return bounds


def effective_bounds(precision: str, tolerance: Mapping[str, Any] | None,
                     speed: float | None = None) -> tuple[dict[str, float], list[str]]:
    """The bounds verify applies (the project's, tightened by the manifest) and a note per ignored loosening."""
    tolerance = tolerance or {}
    bounds, notes = project_bounds(precision, speed), []
    for key, rule in list(bounds.items()):
        value = tolerance.get(key)
        if value is None:
            continue
        if value > rule:
            notes.append(f"manifest tolerance.{key} {value:.4g} is looser than the project's {precision} rule "
                         f"{rule:.4g}: ignored")
        else:
            bounds[key] = float(value)
    return bounds, notes


def int8_error_figures(y: Any, reference: Any) -> dict[str, float]:
    """Per-window error e = max_c |y - ref| of int8 outputs: median, p90, max (m/s), as int8's bounds read them."""
    import numpy as np

    err = np.abs(np.asarray(y, np.float64) - np.asarray(reference, np.float64)).reshape(len(reference), -1).max(axis=1)
    if not err.size:
        return {"p50_abs": 0.0, "p90_abs": 0.0, "max_abs": 0.0}
    return {"p50_abs": float(np.median(err)), "p90_abs": float(np.quantile(err, 0.9)), "max_abs": float(err.max())}
