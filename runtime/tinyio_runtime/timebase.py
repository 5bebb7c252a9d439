"""What the timestamps of a recording say: its sample rate and whether they are in seconds.

Every reader and every command takes the rate from the timestamps rather than assuming the model's
200 Hz: a 100 Hz recording read as 200 Hz feeds 2-second windows to a 1-second model. Timestamps in
milliseconds (Android's ``SensorEvent`` log, most phone apps), microseconds or nanoseconds give an
implausible rate in seconds; they are named, not silently misread. Time stamps written with too few digits
(epoch seconds rounded to 1 s: most consecutive samples share one value) are named too
(:func:`quantisation_problem`), instead of every repeat being dropped in silence.

Only numpy.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

DEFAULT_RATE_HZ = 200.0  # the rate TinyIO and RoNIN's models are trained at
RATE_TOLERANCE = 0.02  # a recording within 2 % of the model's rate is taken frame for frame (as RoNIN does)
# IMU rates phones and IMU loggers deliver; outside this range the timestamps are not in seconds
MIN_PLAUSIBLE_RATE_HZ = 1.0
MAX_PLAUSIBLE_RATE_HZ = 20000.0
_SMALLER_UNITS = (("milliseconds", 1e-3), ("microseconds", 1e-6), ("nanoseconds", 1e-9))
TIME_UNITS = (("seconds", 1.0),) + _SMALLER_UNITS
# more repeated time stamps than this fraction of the samples: the times were written with too few digits
QUANTISED_REPEAT_FRACTION = 0.2
CHECK_CHUNK = 1 << 16  # samples a check works on at a time (bounded temporaries)


def median_step(t) -> float:
    """Median of the positive steps between finite timestamps (NaN when there are none)."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    t = t[np.isfinite(t)]
    if t.shape[0] < 2:
        return float("nan")
    dt = np.diff(t)
    dt = dt[dt > 0]
    return float(np.median(dt)) if dt.size else float("nan")


def estimate_rate_hz(t) -> float:
    """Sample rate in Hz from the median step of timestamps in seconds (NaN when it cannot be told)."""
    step = median_step(t)
    return 1.0 / step if step > 0 else float("nan")


def mean_rate_hz(t) -> float:
    """Sample rate from the span: (N - 1) / (t_last - t_first) over the finite timestamps."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    t = t[np.isfinite(t)]
    if t.shape[0] < 2 or not t[-1] > t[0]:
        return float("nan")
    return float((t.shape[0] - 1) / (t[-1] - t[0]))


def time_unit_problem(t) -> Optional[str]:
    """None when ``t`` looks like seconds at an IMU rate; else why not, naming the unit it looks like.

    E.g. ``"timestamps look like milliseconds (median step 5: 200 Hz in milliseconds, 0.2 Hz in seconds)"``.
    """
    step = median_step(t)
    if not step > 0:
        return None  # too few samples to tell; the caller's length checks speak
    rate = 1.0 / step
    if MIN_PLAUSIBLE_RATE_HZ <= rate <= MAX_PLAUSIBLE_RATE_HZ:
        return None
    if rate < MIN_PLAUSIBLE_RATE_HZ:
        for unit, scale in _SMALLER_UNITS:
            in_unit = 1.0 / (step * scale)
            if MIN_PLAUSIBLE_RATE_HZ <= in_unit <= MAX_PLAUSIBLE_RATE_HZ:
                return (f"timestamps look like {unit} (median step {step:.6g}: {in_unit:.4g} Hz in {unit}, "
                        f"{rate:.3g} Hz in seconds); give them in seconds")
    return (f"the timestamps give an implausible sample rate of {rate:.3g} Hz (median step {step:.3g}); "
            f"expected seconds at {MIN_PLAUSIBLE_RATE_HZ:g}-{MAX_PLAUSIBLE_RATE_HZ:g} Hz")


def is_at_rate(t, rate_hz: float, tolerance: float = RATE_TOLERANCE) -> bool:
    """True when both the median and the mean rate of ``t`` are within ``tolerance`` of ``rate_hz``.

    Both, so that neither a few long gaps (mean) nor a jittered clock whose median step is off (median)
    passes a recording at another rate for one at the model's.
    """
    rates = (estimate_rate_hz(t), mean_rate_hz(t))
    return all(np.isfinite(r) and abs(r / float(rate_hz) - 1.0) <= tolerance for r in rates)


def frames_per_minute(t, default: int = 12000) -> int:
    """Frames in one minute at the rate of ``t`` (RTE's window); RoNIN's 12000 for 200 Hz data.

    Within :data:`RATE_TOLERANCE` of 200 Hz the result is exactly RoNIN's ``pred_per_min = 200 * 60``, so
    RoNIN-layout data scores as in RoNIN's tables; otherwise one minute at the mean rate.
    """
    if is_at_rate(t, DEFAULT_RATE_HZ):
        return int(round(60 * DEFAULT_RATE_HZ))
    rate = mean_rate_hz(t)
    if not np.isfinite(rate):
        return int(default)
    return max(int(round(60.0 * rate)), 1)


def plausible_units(step) -> list:
    """The names of the :data:`TIME_UNITS` in which a median time step of ``step`` gives an IMU rate
    (:data:`MIN_PLAUSIBLE_RATE_HZ` to :data:`MAX_PLAUSIBLE_RATE_HZ`), smallest unit last."""
    if not step > 0:
        return []
    return [name for name, scale in TIME_UNITS
            if MIN_PLAUSIBLE_RATE_HZ <= 1.0 / (step * scale) <= MAX_PLAUSIBLE_RATE_HZ]


def quantised_message(samples: int, repeats: int, quantum: float, unit: str = "s") -> Optional[str]:
    """The one-line reason to refuse time stamps of which ``repeats`` of ``samples`` repeat the time before
    them (more than :data:`QUANTISED_REPEAT_FRACTION`), ``quantum`` the smallest step between distinct
    times (in ``unit``); None when there are not that many repeats."""
    if samples < 3 or repeats <= QUANTISED_REPEAT_FRACTION * samples:
        return None
    step = f"{quantum:.6g} {unit}" if quantum > 0 else "one value"
    return (f"time stamps look quantised to {step}: {repeats} of {samples} samples repeat the time stamp "
            f"before them ({samples - repeats} distinct times); write the times with more digits")


def quantisation_problem(t, chunk: int = CHECK_CHUNK) -> Optional[str]:
    """None unless the finite time stamps ``t`` (seconds, in recording order) look quantised: more than
    :data:`QUANTISED_REPEAT_FRACTION` of them equal the one before. Then why, naming the quantum (the
    smallest step between distinct times) and the counts (:func:`quantised_message`). Works ``chunk``
    samples at a time, so its temporaries stay small whatever the length."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    samples, repeats, quantum, last = 0, 0, math.inf, None
    for start in range(0, t.shape[0], chunk):
        c = t[start:start + chunk]
        c = c[np.isfinite(c)]
        if not c.size:
            continue
        samples += c.shape[0]
        steps = np.diff(c, prepend=last) if last is not None else np.diff(c)
        repeats += int(np.count_nonzero(steps == 0))
        positive = steps[steps > 0]
        if positive.size:
            quantum = min(quantum, float(positive.min()))
        last = c[-1]
    return quantised_message(samples, repeats, quantum if math.isfinite(quantum) else 0.0)


def time_problem(t) -> Optional[str]:
    """The one check every reader makes of time stamps in seconds: quantised (:func:`quantisation_problem`),
    or not seconds (:func:`time_unit_problem`, judged on the first :data:`CHECK_CHUNK` samples: the unit is
    a matter of orders of magnitude). None when they are fine."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    return quantisation_problem(t) or time_unit_problem(t[:CHECK_CHUNK])
