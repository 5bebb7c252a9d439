"""A step-counting pedestrian dead-reckoner (PDR): the baseline a learned inertial odometer is compared with.

RoNIN and RIDI report PDR beside their networks; this is the naive one, fed the same orientation as the
model (``rotor * game_rv``), so a model that loses to it has learned less than counting steps.

The definition (:func:`pdr_trajectory`):

1. **Steps** (:func:`detect_steps`): ``|a|`` (orientation-free, so any carry) linearly resampled onto a
   uniform :data:`GRID_HZ` grid, smoothed by a centred moving average of :data:`SMOOTH_SECONDS` applied
   twice (a triangular low-pass, ~3 Hz); a step is a local maximum whose prominence (its height over the
   higher of the two minima within :data:`PROMINENCE_WINDOW_SECONDS` on either side) is at least
   :data:`MIN_PROMINENCE` m/s^2, keeping the highest peaks at least :data:`MIN_STEP_SECONDS` apart.
2. **Step length** (:func:`step_lengths`): fixed :data:`STEP_LENGTH_M` (0.7 m) by default, the naive
   baseline's; ``"frequency"``: linear in the step frequency, ``L = STEP_LENGTH_M + FREQUENCY_SLOPE *
   (f - REFERENCE_FREQUENCY_HZ)`` clamped to ``[MIN_STEP_M, MAX_STEP_M]`` (an assumed slope, not fitted to a
   person: longer steps at a higher cadence, as in running).
3. **Heading** (:func:`step_headings`): the device axis (x, y or z) that is on average the most horizontal
   over the recording (the screen's top when texting, the screen's normal in a pocket), projected on the
   horizontal plane of ``rotor * game_rv``; each step's heading is the direction of the mean projection
   over that step's interval (at most the median step interval back). A constant offset (the axis may
   point backwards or sideways) is what the aligned metrics remove; what counts is that the heading turns
   with the walker.
4. **Positions**: the origin at the recording's first time, then one position per step, ``p_k = p_{k-1} +
   L_k (cos h_k, sin h_k)`` at the step's time, the last one repeated at the recording's end: a
   trajectory ``t, xy`` like the reckoner's (linear between its points).

Only numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .frames import quat_mul, quat_normalize, quat_rotate

GRID_HZ = 100.0
SMOOTH_SECONDS = 0.15  # moving-average width, applied twice
MIN_PROMINENCE = 1.0  # m/s^2: a step's |a| peak over its surroundings (walking: 2-6; a still phone: noise)
PROMINENCE_WINDOW_SECONDS = 0.5  # each side
MIN_STEP_SECONDS = 0.25  # at most 4 steps a second (sprinting cadence)
MAX_STEP_SECONDS = 2.0  # a longer pause is not a step's interval (for the frequency and the heading)
STEP_LENGTH_M = 0.7
REFERENCE_FREQUENCY_HZ = 1.8  # a typical walking cadence, where the frequency model gives STEP_LENGTH_M
FREQUENCY_SLOPE = 0.3  # m per Hz of step frequency (assumed)
MIN_STEP_M, MAX_STEP_M = 0.3, 1.5
STEP_LENGTH_MODELS = ("fixed", "frequency")


def describe(step_length_model: str = "fixed") -> str:
    """One line defining the step counter with these constants, for reports."""
    length = (f"{STEP_LENGTH_M:g} m a step" if step_length_model == "fixed" else
              f"{STEP_LENGTH_M:g} m + {FREQUENCY_SLOPE:g} m/Hz x (cadence - {REFERENCE_FREQUENCY_HZ:g} Hz) a step")
    return (f"steps at peaks of low-passed |a| (prominence >= {MIN_PROMINENCE:g} m/s^2, >= {MIN_STEP_SECONDS:g} s "
            f"apart), {length}, heading of the most horizontal device axis in the model's frame")


@dataclass
class PDRResult:
    """A step counter's trajectory: ``t`` (M,) s and ``xy`` (M, 2) m (the origin at the first time, one row
    per step, the last repeated at the end), and per step: ``step_t``, ``step_length`` (m), ``heading``
    (rad, world frame of ``rotor * game_rv``); ``axis`` the device axis used for the heading (0, 1, 2)."""

    t: np.ndarray
    xy: np.ndarray
    step_t: np.ndarray
    step_length: np.ndarray
    heading: np.ndarray
    axis: int
    step_length_model: str = "fixed"

    @property
    def steps(self) -> int:
        return int(self.step_t.shape[0])

    @property
    def distance(self) -> float:
        return float(np.sum(self.step_length))


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over ``n`` samples (odd; shrinking at the ends so the mean is unbiased)."""
    if n <= 1 or x.shape[0] == 0:
        return x.copy()
    half = n // 2
    c = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(x.shape[0])
    lo = np.clip(idx - half, 0, x.shape[0])
    hi = np.clip(idx + half + 1, 0, x.shape[0])
    return (c[hi] - c[lo]) / (hi - lo)


def _uniform_magnitude(t: np.ndarray, accel: np.ndarray):
    """``|a|`` on a uniform :data:`GRID_HZ` grid over the finite samples: ``(t_grid, magnitude)``."""
    mag = np.linalg.norm(accel, axis=1)
    ok = np.isfinite(t) & np.isfinite(mag)
    t, mag = t[ok], mag[ok]
    if t.shape[0] < 2 or not t[-1] > t[0]:
        return np.zeros(0), np.zeros(0)
    order = np.argsort(t, kind="stable")
    t, mag = t[order], mag[order]
    grid = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * GRID_HZ)) + 1) / GRID_HZ
    return grid, np.interp(grid, t, mag)


def _prominence(s: np.ndarray, peaks: np.ndarray, w: int) -> np.ndarray:
    """Each peak's height over the higher of the minima within ``w`` samples on either side."""
    n = s.shape[0]
    out = np.empty(peaks.shape[0])
    for k, p in enumerate(peaks.tolist()):
        left = s[max(p - w, 0):p + 1].min()
        right = s[p:min(p + w + 1, n)].min()
        out[k] = s[p] - max(left, right)
    return out


def detect_steps(t, accel, *, min_prominence: float = MIN_PROMINENCE,
                 min_step_seconds: float = MIN_STEP_SECONDS) -> np.ndarray:
    """Times (S,) in seconds of the steps in accelerometer samples ``accel`` (N, 3) m/s^2 at times ``t``
    (N,): peaks of the low-passed ``|a|`` (the module docstring, step 1). Non-finite samples are skipped."""
    t = np.asarray(t, np.float64).reshape(-1)
    accel = np.asarray(accel, np.float64)
    if accel.shape != (t.shape[0], 3):
        raise ValueError(f"accel must be (len(t), 3), got {accel.shape}")
    grid, mag = _uniform_magnitude(t, accel)
    if grid.shape[0] < 3:
        return np.zeros(0)
    n = max(int(round(SMOOTH_SECONDS * GRID_HZ)) | 1, 1)
    s = _moving_average(_moving_average(mag, n), n)
    # local maxima (a flat top counts once, at its first sample)
    rising = s[1:-1] > s[:-2]
    not_falling_after = s[1:-1] >= s[2:]
    peaks = np.flatnonzero(rising & not_falling_after) + 1
    if peaks.size == 0:
        return np.zeros(0)
    prom = _prominence(s, peaks, int(round(PROMINENCE_WINDOW_SECONDS * GRID_HZ)))
    peaks = peaks[prom >= min_prominence]
    # the highest peaks first, each keeping its neighbourhood of min_step_seconds
    min_gap = int(round(min_step_seconds * GRID_HZ))
    kept = np.zeros(s.shape[0], bool)
    taken = np.zeros(s.shape[0], bool)
    for p in peaks[np.argsort(-s[peaks], kind="stable")].tolist():
        if taken[p]:
            continue
        kept[p] = True
        taken[max(p - min_gap + 1, 0):p + min_gap] = True
    return grid[kept]


def step_lengths(step_t, model: str = "fixed") -> np.ndarray:
    """(S,) step lengths in metres for steps at times ``step_t`` (S,): :data:`STEP_LENGTH_M` each
    (``"fixed"``), or linear in each step's frequency (``"frequency"``; the module docstring, step 2; a step
    after a pause longer than :data:`MAX_STEP_SECONDS` takes the median frequency)."""
    step_t = np.asarray(step_t, np.float64).reshape(-1)
    if model not in STEP_LENGTH_MODELS:
        raise ValueError(f"step length model must be one of {', '.join(STEP_LENGTH_MODELS)}, got {model!r}")
    if model == "fixed" or step_t.shape[0] < 2:
        return np.full(step_t.shape[0], STEP_LENGTH_M)
    dt = np.diff(step_t)
    usable = dt <= MAX_STEP_SECONDS
    median_dt = float(np.median(dt[usable])) if np.any(usable) else 1.0 / REFERENCE_FREQUENCY_HZ
    dt = np.concatenate([[median_dt], np.where(usable, dt, median_dt)])
    length = STEP_LENGTH_M + FREQUENCY_SLOPE * (1.0 / dt - REFERENCE_FREQUENCY_HZ)
    return np.clip(length, MIN_STEP_M, MAX_STEP_M)


def horizontal_axes(q, rotor=None) -> np.ndarray:
    """(N, 3, 2): the horizontal projections (x, y) of the device's x, y and z axes in the frame of
    ``rotor * q`` (``q`` (N, 4) device -> world; ``rotor`` (4,) or None for the identity)."""
    q = quat_normalize(np.asarray(q, np.float64))
    if rotor is not None:
        q = quat_mul(quat_normalize(np.asarray(rotor, np.float64)), q)
    axes = np.stack([quat_rotate(q, np.broadcast_to(e, q.shape[:-1] + (3,))) for e in np.eye(3)], axis=1)
    return axes[..., :2]


def forward_axis(horizontal: np.ndarray) -> int:
    """The device axis (0, 1, 2) whose horizontal projection is on average the longest (the most horizontal
    over the recording): the one whose heading follows the walker's."""
    length = np.linalg.norm(horizontal, axis=-1)
    return int(np.argmax(np.nanmean(length, axis=0)))


def step_headings(t, horizontal_xy, step_t) -> np.ndarray:
    """(S,) heading (rad) of each step: the direction of the mean of ``horizontal_xy`` (N, 2) over the
    step's interval (since the previous step, at most the median interval back: the first step and a step
    after a pause look back that far). A step whose interval holds no sample takes the nearest sample's."""
    t = np.asarray(t, np.float64).reshape(-1)
    h = np.asarray(horizontal_xy, np.float64)
    step_t = np.asarray(step_t, np.float64).reshape(-1)
    if step_t.shape[0] == 0:
        return np.zeros(0)
    ok = np.isfinite(t) & np.isfinite(h).all(axis=1)
    t, h = t[ok], h[ok]
    dt = np.diff(step_t)
    typical = float(np.median(dt[dt <= MAX_STEP_SECONDS])) if np.any(dt <= MAX_STEP_SECONDS) else 0.5
    starts = np.concatenate([[step_t[0] - typical], step_t[:-1]])
    starts = np.maximum(starts, step_t - typical)  # after a pause: the step's own stretch, not the pause
    csum = np.concatenate([np.zeros((1, 2)), np.cumsum(h, axis=0)])
    lo = np.searchsorted(t, starts, side="left")
    hi = np.searchsorted(t, step_t, side="right")
    mean = csum[hi] - csum[lo]
    empty = hi <= lo
    if np.any(empty) and t.shape[0]:
        nearest = np.clip(np.searchsorted(t, step_t[empty]), 0, t.shape[0] - 1)
        mean[empty] = h[nearest]
    return np.arctan2(mean[:, 1], mean[:, 0])


def pdr_trajectory(t, accel, game_rv, rotor=None, *, step_length_model: str = "fixed",
                   axis: Optional[int] = None, origin=(0.0, 0.0)) -> PDRResult:
    """The step counter's trajectory of a recording (the module docstring): ``t`` (N,) s, ``accel`` (N, 3)
    m/s^2 device frame, ``game_rv`` (N, 4) device -> world (w, x, y, z), ``rotor`` as the model uses it.
    ``axis`` forces the heading's device axis (default: :func:`forward_axis`). Raises ``ValueError`` for
    mismatched shapes or fewer than two finite time stamps."""
    t = np.asarray(t, np.float64).reshape(-1)
    accel = np.asarray(accel, np.float64)
    game_rv = np.asarray(game_rv, np.float64)
    if accel.shape != (t.shape[0], 3) or game_rv.shape != (t.shape[0], 4):
        raise ValueError(f"t (N,), accel (N, 3), game_rv (N, 4) expected, got {t.shape}, {accel.shape}, "
                         f"{game_rv.shape}")
    finite_t = t[np.isfinite(t)]
    if finite_t.shape[0] < 2:
        raise ValueError("the step counter needs at least two finite time stamps")
    good_q = np.isfinite(game_rv).all(axis=1) & (np.linalg.norm(np.nan_to_num(game_rv), axis=1) > 0)
    horizontal = np.full((t.shape[0], 3, 2), np.nan)
    horizontal[good_q] = horizontal_axes(game_rv[good_q], rotor)
    use_axis = forward_axis(horizontal[good_q]) if axis is None else int(axis)
    order = np.argsort(t, kind="stable")
    ts, hs = t[order], horizontal[order, use_axis]
    step_t = detect_steps(t, accel)
    length = step_lengths(step_t, step_length_model)
    heading = step_headings(ts, hs, step_t)
    moves = length[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    o = np.asarray(origin, np.float64).reshape(2)
    xy = np.vstack([o, o + np.cumsum(moves, axis=0)])
    times = np.concatenate([[finite_t.min()], step_t])
    if times[-1] < finite_t.max():
        times = np.concatenate([times, [finite_t.max()]])
        xy = np.vstack([xy, xy[-1:]])
    return PDRResult(t=times, xy=xy, step_t=step_t, step_length=length, heading=heading, axis=use_axis,
                     step_length_model=step_length_model)


def recording_pdr(rec, *, step_length_model: str = "fixed") -> PDRResult:
    """:func:`pdr_trajectory` of a :class:`~tinyio_runtime.recording.Recording` with its orientation (fill a
    missing one first with :func:`tinyio_runtime.orientation.resolve_orientation`). Raises ``ValueError``."""
    if rec.game_rv is None:
        raise ValueError(f"{rec.path}: no orientation for the step counter's heading (resolve it first)")
    return pdr_trajectory(rec.t, rec.accel, rec.game_rv, rec.rotor, step_length_model=step_length_model)
