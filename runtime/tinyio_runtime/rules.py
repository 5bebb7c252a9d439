"""The project's accuracy bounds per precision (numpy only): one table for `tinyio_export verify` and the port check.

verify applies them to every exported artifact (`tinyio_export.verify_rules` builds on these numbers), and
`tinyio_runtime.conformance` caps a kit's tolerances at them: a kit is written into the export folder, so its
numbers are claims that may only make a bound tighter, never looser (a kit edited to 1e9 still judges by these).

* fp32: max |dv| <= 1e-4 m/s, |dATE| <= 0.1 %; fp16: 2e-2 m/s, 1 %. fp16's bound follows from half precision's
  arithmetic, not from a wish: a model's fp16 error is about its float32-vs-float64 error x 2^13 (the ratio of
  the two unit roundoffs); the bundled checkpoint's is 1.7e-6 m/s in float32, and its all-fp16 file's largest
  error over 9000 real windows is 0.0165 m/s (0.0137-0.0209 with any layers kept in float32; 1e-2, the earlier
  bound, was exceeded on about 0.3 % of real windows, so a gate drawing fresh windows failed it at random);
  2e-2 is about 1.7 % of a walking speed, and another checkpoint's file is off by 0.05 m/s and more;
* int8: the per-window error e = max over (vx, vy) of |dv|: median <= 5 %, p90 <= 10 %, max <= 100 % of the
  typical speed s (the median |v_ref| of the windows, at least 0.1 m/s); |dATE| <= 5 %;
* the streaming contract's estimate interval: 10 samples at 200 Hz (a position may drift by the velocity bound
  times this per estimate).
"""

from __future__ import annotations

from typing import Any, Dict

import numpy as np

PRECISIONS = ("fp32", "fp16", "int8")
FIXED_MAX_ABS: Dict[str, float] = {"fp32": 1e-4, "fp16": 2e-2}  # m/s, on real windows
ATE_CHANGE_PCT: Dict[str, float] = {"fp32": 0.1, "fp16": 1.0, "int8": 5.0}  # either way
INT8_SPEED_FRACTIONS: Dict[str, float] = {"p50_abs": 0.05, "p90_abs": 0.10, "max_abs": 1.0}
MIN_TYPICAL_SPEED = 0.1  # m/s: windows of a phone at rest still get a usable scale
CONTRACT_STEP = 10  # samples between estimates (the exported files' `tinyio.step`)
CONTRACT_RATE_HZ = 200  # the model's sample rate (`tinyio.sample_rate_hz`)
STEP_SECONDS = CONTRACT_STEP / CONTRACT_RATE_HZ


def typical_speed(velocities: Any) -> float:
    """The median |v| (m/s) of velocities (N, 2), floored at MIN_TYPICAL_SPEED."""
    v = np.asarray(velocities, np.float64).reshape(len(velocities), -1)
    speeds = np.linalg.norm(v, axis=1)
    speeds = speeds[np.isfinite(speeds)]
    return max(float(np.median(speeds)) if speeds.size else 0.0, MIN_TYPICAL_SPEED)


def window_ceilings(precision: str, speed: float) -> Dict[str, float]:
    """The project's per-window bounds of `precision` (m/s): max_abs, and for int8 p50_abs / p90_abs too."""
    if precision in FIXED_MAX_ABS:
        return {"max_abs": FIXED_MAX_ABS[precision]}
    if precision != "int8":
        raise ValueError(f"unknown precision {precision!r}")
    return {key: fraction * speed for key, fraction in INT8_SPEED_FRACTIONS.items()}


def per_window_errors(got: Any, expected: Any) -> np.ndarray:
    """e = max over the components of |got - expected|, one per window (non-finite outputs give inf)."""
    diff = np.abs(np.asarray(got, np.float64) - np.asarray(expected, np.float64)).reshape(len(expected), -1)
    diff[~np.isfinite(diff)] = np.inf
    return diff.max(axis=1) if diff.size else np.zeros(0)
