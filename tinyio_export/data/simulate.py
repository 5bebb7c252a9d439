"""Synthetic pedestrian + phone IMU sequences in RoNIN's on-disk layout (numpy only, no torch).

Model
-----
* **Walker**: horizontal speed ``s(t)`` (standing, starts, stops, speed
  changes between 0.45 and 1.7 m/s, 70 % of them near a preferred 1.2 m/s
  (:data:`WALK_SPEED`), with a +-3 % slow modulation, so walking speeds lie
  in [0.4, 1.8] m/s) and heading ``psi(t)`` (sharp turns, long curves and a
  slow meander). Speed and heading changes are quintic smoothstep ramps, so
  position, velocity and acceleration are C2.
* **Gait**: step frequency ``f = cadence * (1.45 + 0.45 (s - 0.4))`` Hz
  (:data:`STEP_FREQ`; 1.4-2.3 Hz over the walking range); the torso bounces
  vertically (step frequency, plus a 2nd harmonic; a displacement, so its
  acceleration grows with ``f^2``), surges forward (step frequency) and sways
  laterally (stride = half step frequency) with accelerations that grow only
  mildly with speed (:data:`GAIT_ACCEL`), and rotates about the vertical at
  stride frequency (:data:`TORSO_YAW`); heel strikes shake the phone at the
  step's harmonics 2-13 (:data:`IMPACT`, ~3-30 Hz). All gait motion vanishes
  at standstill. The constants are set from measurements on real phone walks
  (``benchmarks/sim_vs_real.py``, docs/simulator-realism.md).
* **Phone placement** (per sequence): ``hand`` (held in front, screen up,
  tilted), ``pocket`` (trouser pocket: rides the thigh swing at stride
  frequency) or ``bag`` (shoulder bag: pendulum swing). Each has a base
  orientation relative to the body, slow orientation changes and
  placement-specific sway; the phone position is the torso position plus a
  lever arm that rotates with the heading.
* **Ground truth**: ``tango_pos`` = torso position (as RoNIN's body-mounted
  Tango), ``tango_ori`` = true phone orientation, ``start_calibration`` =
  identity.
* **Sensors** (phone grade, see :data:`PHONE_IMU`): gyroscope = true body
  angular rate + constant bias (stored in ``imu_init_gyro_bias``) + random
  walk + white noise; accelerometer = ``R^T (a_world + g z)`` at the phone,
  plus bias random walk and white noise, stored uncalibrated as
  ``acce = accel / imu_acce_scale + imu_acce_bias``; ``game_rv`` = true
  orientation with an arbitrary initial yaw and a slow yaw drift.

Exactness: every trajectory quantity is an analytic function of time carried
with its first two derivatives (a small forward-mode "jet"), so gyro and
accelerometer are exact derivatives of the simulated pose. The only
numerical integrals (walker path from velocity, gait phase from frequency)
use the trapezoid rule with the Euler-Maclaurin end correction (O(h^4)), so
the stored positions agree with the analytic velocities/accelerations to
~1e-9 m. Noise and bias draws come from a separate random stream, so
``noise=False`` gives the same trajectory as ``noise=True`` for a seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import numpy as np

from tinyio_runtime import frames
from tinyio_runtime.ronin import write_sequence

from ..writes import guarded_output

__all__ = [
    "GRAVITY",
    "PLACEMENTS",
    "PHONE_IMU",
    "SEQUENCE_KEYS",
    "simulate_sequence",
    "simulate_dataset",
    "sequence_seed",
]

GRAVITY = 9.81
# Bumped whenever the simulated signals change (it names the bundled data's cache folder).
SIMULATOR_VERSION = 4
# Bounds of one simulated sequence: a sequence is simulated whole in memory, ~15 MB per minute at 200 Hz
# (measured on simulator v3: 153 MB peak for 10 minutes), so an hour is ~0.9 GB; RoNIN's recordings are 2-10 minutes.
MAX_MINUTES = 60.0
MAX_RATE_HZ = 2000.0
MAX_SEQUENCES = 10000
SURGE_PHASE = 0.0  # rad, surge relative to the bounce's fundamental

#: Walking speeds (m/s): most walks near a preferred speed, the rest spread over the whole range.
WALK_SPEED = {"min": 0.45, "max": 1.7, "preferred": 1.2, "preferred_sd": 0.25, "preferred_share": 0.7}
#: Running speeds (m/s), the ``run`` gait: jogging to a fast run (the bounce and impacts grow with speed).
RUN_SPEED = {"min": 1.8, "max": 3.4, "preferred": 2.5, "preferred_sd": 0.35, "preferred_share": 0.7}
#: Running step frequency (Hz) = cadence * (at_1.8 + per_ms * (speed - 1.8)): runners lengthen the stride more
#: than they quicken the step (150-185 steps a minute from jogging to a fast run).
RUN_STEP_FREQ = {"at_1.8": 2.5, "per_ms": 0.15}
GAITS = {"walk": WALK_SPEED, "run": RUN_SPEED}
#: Step frequency (Hz) = cadence * (at_0.4 + per_ms * (speed - 0.4)), cadence drawn per walker.
STEP_FREQ = {"at_0.4": 1.45, "per_ms": 0.45, "cadence": (0.95, 1.12)}
#: Gait amplitudes given as accelerations (m/s^2, sinusoid amplitude at full walking, drawn per walker), turned
#: into displacements by the instantaneous step frequency (``a / omega^2``): a hand-held phone's horizontal
#: acceleration barely grows with speed (measured on real walks, docs/simulator-realism.md), while the vertical
#: bounce stays a displacement (its acceleration grows with the step frequency squared, as measured too).
GAIT_ACCEL = {"surge": (0.5, 1.0), "sway": (0.4, 0.8), "hand_fore_aft": (0.15, 0.45)}
#: Torso axial rotation (yaw) at stride frequency (half the step frequency), amplitude in rad per walker.
TORSO_YAW = (0.02, 0.06)
#: Heel-strike vibration reaching the phone: harmonics 2..IMPACT_HARMONICS of the step frequency, the n-th with
#: amplitude ``a * IMPACT_DECAY**(n-2)`` (acceleration m/s^2 per axis: vertical, forward, lateral; angular
#: rate rad/s about each axis of the phone's mount), and a slow step-to-step phase wander (rad RMS) that
#: smears the spectral lines.
IMPACT_HARMONICS = 13
IMPACT_DECAY = 0.75
IMPACT = {"vertical": (0.7, 1.7), "horizontal": (0.28, 0.63), "rate": (0.11, 0.22), "phase_wander": 0.15}

PLACEMENTS = ("hand", "pocket", "bag")
#: Every placement :func:`simulate_sequence` knows: the default three (which the bundled splits cycle through,
#: so those stay as they were) and ``swing`` (in the hand of an arm swinging at the walker's side).
ALL_PLACEMENTS = PLACEMENTS + ("swing",)
SEQUENCE_KEYS = ("ts", "gyro_uncalib", "acce", "game_rv", "tango_pos", "tango_ori")

#: Phone-grade sensor error model (per-axis standard deviations).
PHONE_IMU = {
    "gyro_noise": 0.005,      # rad/s, white noise per sample
    "gyro_bias": 0.01,        # rad/s, constant bias
    "gyro_bias_rw": 2e-4,     # rad/s/sqrt(s), bias random walk
    "accel_noise": 0.03,      # m/s^2, white noise per sample
    "accel_bias": 0.05,       # m/s^2, constant bias (imu_acce_bias)
    "accel_bias_rw": 1e-3,    # m/s^2/sqrt(s), bias random walk (not in info)
    "accel_scale": 0.01,      # relative scale error (imu_acce_scale = 1 + e)
    "yaw_drift_rate": 2.5e-4,  # rad/s, constant game_rv yaw drift rate (~0.9 deg/min)
    "yaw_drift_rw": 2e-4,     # rad/sqrt(s), game_rv yaw random walk
}

_X = np.array([1.0, 0.0, 0.0])
_Y = np.array([0.0, 1.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])

# --------------------------------------------------------------------------- jets


class _Jet:
    """A signal with its first two time derivatives: (v, d1, d2); arithmetic applies the chain rule."""

    __slots__ = ("v", "d1", "d2")
    __array_ufunc__ = None  # make numpy scalars/arrays defer to our __rmul__/__radd__

    def __init__(self, v, d1=0.0, d2=0.0):
        self.v, self.d1, self.d2 = v, d1, d2

    @staticmethod
    def lift(o):
        return o if isinstance(o, _Jet) else _Jet(o, 0.0, 0.0)

    def __add__(self, o):
        o = _Jet.lift(o)
        return _Jet(self.v + o.v, self.d1 + o.d1, self.d2 + o.d2)

    __radd__ = __add__

    def __neg__(self):
        return _Jet(-self.v, -self.d1, -self.d2)

    def __sub__(self, o):
        return self + (-_Jet.lift(o))

    def __rsub__(self, o):
        return _Jet.lift(o) - self

    def __mul__(self, o):
        if not isinstance(o, _Jet):
            return _Jet(self.v * o, self.d1 * o, self.d2 * o)
        return _Jet(
            self.v * o.v,
            self.d1 * o.v + self.v * o.d1,
            self.d2 * o.v + 2.0 * self.d1 * o.d1 + self.v * o.d2,
        )

    __rmul__ = __mul__

    def apply(self, f, df, ddf):
        """``f(self)`` for a scalar function with derivatives ``df``, ``ddf``."""
        g1 = df(self.v)
        return _Jet(f(self.v), g1 * self.d1, ddf(self.v) * self.d1**2 + g1 * self.d2)

    def sin(self):
        s, c = np.sin(self.v), np.cos(self.v)
        return _Jet(s, c * self.d1, -s * self.d1**2 + c * self.d2)

    def cos(self):
        s, c = np.sin(self.v), np.cos(self.v)
        return _Jet(c, -s * self.d1, -c * self.d1**2 - s * self.d2)


def _smoothstep(x):
    """Quintic smoothstep S(x) on [0, 1] and its derivatives (all vanish at 0 and 1 except S)."""
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * x * x * (1.0 - x) ** 2, 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)


def _ramps(t, starts, durs, deltas) -> _Jet:
    """Sum of non-overlapping smoothstep ramps: event k adds ``deltas[k]`` over ``[starts[k], starts[k]+durs[k]]``."""
    z = np.zeros_like(t)
    if len(starts) == 0:
        return _Jet(z, z.copy(), z.copy())
    starts, durs, deltas = (np.asarray(a, dtype=np.float64) for a in (starts, durs, deltas))
    idx = np.searchsorted(starts, t, side="right") - 1
    valid = idx >= 0
    i = np.maximum(idx, 0)
    cum = np.concatenate([[0.0], np.cumsum(deltas)])
    d = durs[i]
    x = np.clip((t - starts[i]) / d, 0.0, 1.0)
    s0, s1, s2 = _smoothstep(x)
    dl = deltas[i]
    return _Jet(
        np.where(valid, cum[i] + dl * s0, 0.0),
        np.where(valid, dl * s1 / d, 0.0),
        np.where(valid, dl * s2 / d**2, 0.0),
    )


def _sines(t, rng, amp, period_range, k=3) -> _Jet:
    """Slow smooth random process: sum of ``k`` sinusoids with random periods/phases, RMS ~ ``amp``."""
    periods = rng.uniform(period_range[0], period_range[1], k)
    phases = rng.uniform(0.0, 2.0 * np.pi, k)
    a = amp * np.sqrt(2.0 / k) * rng.uniform(0.6, 1.4, k)
    w = 2.0 * np.pi / periods
    arg = t[:, None] * w + phases
    s, c = np.sin(arg), np.cos(arg)
    return _Jet(s @ a, c @ (a * w), -(s @ (a * w * w)))


def _integrate(rate: _Jet, h: float, x0: float) -> _Jet:
    """Jet of ``x(t) = x0 + int rate``: trapezoid + Euler-Maclaurin end correction (O(h^4))."""
    f, f1 = rate.v, rate.d1
    x = np.empty_like(f)
    x[0] = 0.0
    np.cumsum(0.5 * h * (f[1:] + f[:-1]), out=x[1:])
    x -= (h * h / 12.0) * (f1 - f1[0])
    return _Jet(x + x0, f, f1)


def _axis_factor(axis, angle: _Jet):
    """Elementary rotation about a fixed axis: quaternion (N, 4) and its body rate (N, 3)."""
    half = 0.5 * angle.v
    q = np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axis], axis=1)
    return q, angle.d1[:, None] * axis


def _chain(factors, n):
    """Compose ``F1 F2 ... Fn`` and the body angular rate ``sum_i conj(F_{>i}) w_i F_{>i}``."""
    q_acc = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    omega = np.zeros((n, 3))
    for q_i, w_i in reversed(factors):
        if w_i is not None:
            omega += frames.quat_rotate(frames.quat_conj(q_acc), w_i)
        q_acc = frames.quat_mul(q_i, q_acc)
    return q_acc, omega


def _qaxis(axis, angle):
    return frames.quat_from_axis_angle(axis, angle)


def _random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)

# --------------------------------------------------------------------------- schedules


def _walk_speed(rng, w: dict = WALK_SPEED) -> float:
    """A walking speed: near the preferred speed (normal, clipped) or anywhere in the range (uniform)."""
    if rng.random() < w["preferred_share"]:
        return float(np.clip(rng.normal(w["preferred"], w["preferred_sd"]), w["min"], w["max"]))
    return float(rng.uniform(w["min"], w["max"]))


def _speed_schedule(rng, duration, speeds: dict = WALK_SPEED):
    starts, durs, deltas = [], [], []
    level = 0.0
    t = rng.uniform(1.0, 3.0)  # initial standstill
    while t < duration:
        if level == 0.0:
            target, dur = _walk_speed(rng, speeds), rng.uniform(1.0, 2.5)
        elif rng.random() < 0.22:
            target, dur = 0.0, rng.uniform(1.0, 2.0)
        else:
            target = _walk_speed(rng, speeds)
            dur = 1.0 + 2.0 * abs(target - level)
        starts.append(t)
        durs.append(dur)
        deltas.append(target - level)
        level = target
        t += dur + (rng.uniform(1.0, 8.0) if target == 0.0 else rng.uniform(3.0, 25.0))
    return starts, durs, deltas


def _heading_schedule(rng, duration):
    starts, durs, deltas = [], [], []
    t = rng.uniform(0.5, 6.0)
    while t < duration:
        if rng.random() < 0.5:  # sharp turn, mean rate 0.6-1.3 rad/s, at least 0.8 s
            mag = rng.uniform(np.pi / 6, np.pi)
            dur = max(mag / rng.uniform(0.6, 1.3), 0.8)
        else:  # curve
            mag = rng.uniform(np.pi / 9, 2 * np.pi / 3)
            dur = rng.uniform(4.0, 15.0)
        starts.append(t)
        durs.append(dur)
        deltas.append(mag * rng.choice([-1.0, 1.0]))
        t += dur + rng.uniform(1.0, 12.0)
    return starts, durs, deltas

# --------------------------------------------------------------------------- placements


def _locked_phase(rng) -> float:
    """Phase of a gait-driven phone motion relative to the gait: fixed, with a small per-walker jitter.

    Real phones move in step with the body (a swinging bag, a bobbing hand); a random phase per walker
    would scramble the cue that tells forward from backward.
    """
    return float(rng.normal(0.0, 0.25))


def _placement_model(placement, rng, tau, s, k, phi, inv_w2):
    """Lever arm (heading frame, relative to the torso), dynamic rotations (heading frame) and base quaternion.

    ``inv_w2`` is the jet of ``1 / (2 pi f)^2`` (f the step frequency): an acceleration amplitude times it is the
    displacement amplitude of a motion at step frequency.
    """
    n = tau.shape[0]
    side = rng.choice([-1.0, 1.0])  # +1: right side (negative body y)
    gait = k * (0.6 + 0.4 * s)
    if placement == "hand":
        fore_aft = k * (0.75 + 0.25 * s) * rng.uniform(*GAIT_ACCEL["hand_fore_aft"]) * inv_w2
        tilt = rng.uniform(0.04, 0.08, 2)  # rad, the hand's pitch / roll at step / stride frequency
        off = [
            rng.uniform(0.25, 0.4) + _sines(tau, rng, 0.03, (15, 60)) + fore_aft * (phi + _locked_phase(rng)).sin(),
            -side * rng.uniform(0.05, 0.2) + _sines(tau, rng, 0.03, (15, 60))
            + k * 0.006 * (0.5 * phi + _locked_phase(rng)).sin(),
            rng.uniform(-0.15, 0.05) + _sines(tau, rng, 0.03, (15, 60)) + k * 0.012 * (phi + _locked_phase(rng)).cos(),
        ]
        dyn = [
            (_Z, _sines(tau, rng, 0.15, (20, 90))),
            (_Y, _sines(tau, rng, 0.10, (20, 90)) + gait * tilt[0] * (phi + _locked_phase(rng)).sin()),
            (_X, _sines(tau, rng, 0.08, (20, 90)) + gait * tilt[1] * (0.5 * phi + _locked_phase(rng)).sin()),
        ]
        # portrait, screen up, top forward; tilted towards the user; sometimes landscape
        base = frames.quat_mul(_qaxis(_Z, -np.pi / 2), _qaxis(_X, rng.uniform(0.4, 1.1)))
        base = frames.quat_mul(base, _qaxis(_Z, rng.uniform(-0.2, 0.2)))
        if rng.random() < 0.2:
            base = frames.quat_mul(base, _qaxis(_Z, rng.choice([-1.0, 1.0]) * np.pi / 2))
    elif placement == "pocket":
        hip = np.array([rng.uniform(-0.05, 0.08), -side * rng.uniform(0.1, 0.18), -rng.uniform(0.3, 0.45)])
        arm = rng.uniform(0.12, 0.25)
        theta = gait * rng.uniform(0.3, 0.45) * (0.5 * phi + _locked_phase(rng)).sin()  # thigh swing
        off = [
            hip[0] - arm * theta.sin() + _sines(tau, rng, 0.01, (10, 40)),
            hip[1] + _sines(tau, rng, 0.01, (10, 40)),
            hip[2] - arm * theta.cos() + _sines(tau, rng, 0.01, (10, 40)),
        ]
        dyn = [
            (_Y, theta),
            (_Z, _sines(tau, rng, 0.05, (20, 90)) + gait * 0.05 * (0.5 * phi + _locked_phase(rng)).sin()),
            (_X, _sines(tau, rng, 0.05, (20, 90))),
        ]
        # upright phone (y down), screen forward; optionally upside down / screen backwards
        base = frames.quat_mul(_qaxis(_Z, -np.pi / 2), _qaxis(_X, -np.pi / 2))
        if rng.random() < 0.5:
            base = frames.quat_mul(base, _qaxis(_Z, np.pi))
        if rng.random() < 0.5:
            base = frames.quat_mul(base, _qaxis(_Y, np.pi))
        base = frames.quat_mul(base, frames.quat_from_rotvec(rng.normal(0.0, 0.12, 3)))
    elif placement == "bag":
        arm = rng.uniform(0.2, 0.4)
        pivot = np.array([rng.uniform(-0.1, 0.1), -side * rng.uniform(0.15, 0.25), -rng.uniform(0.3, 0.5) + arm])
        lat = k * rng.uniform(0.05, 0.12) * (0.5 * phi + _locked_phase(rng)).sin() + _sines(tau, rng, 0.03, (8, 30))
        fwd = gait * rng.uniform(0.05, 0.12) * (phi + _locked_phase(rng)).sin() + _sines(tau, rng, 0.03, (8, 30))
        sa, ca, sb, cb = lat.sin(), lat.cos(), fwd.sin(), fwd.cos()
        off = [pivot[0] - arm * sb, pivot[1] + arm * (sa * cb), pivot[2] - arm * (ca * cb)]
        dyn = [(_X, lat), (_Y, fwd), (_Z, _sines(tau, rng, 0.3, (20, 90)))]
        base = _random_quat(rng)
    elif placement == "swing":
        # a pendulum from the shoulder at stride frequency (the arm swings once per two steps), +-15-35 deg
        arm = rng.uniform(0.55, 0.7)
        pivot = np.array([rng.uniform(-0.05, 0.05), -side * rng.uniform(0.18, 0.25), rng.uniform(0.12, 0.25)])
        # (k, not gait: the swing's angle does not grow with speed; its accelerations do, with the frequency)
        fwd = k * rng.uniform(0.3, 0.6) * (0.5 * phi + _locked_phase(rng)).sin() + _sines(tau, rng, 0.03, (8, 30))
        lat = k * rng.uniform(0.02, 0.06) * (phi + _locked_phase(rng)).sin() + _sines(tau, rng, 0.03, (8, 30))
        sa, ca, sb, cb = lat.sin(), lat.cos(), fwd.sin(), fwd.cos()
        off = [pivot[0] - arm * sb, pivot[1] + arm * (sa * cb), pivot[2] - arm * (ca * cb)]
        dyn = [(_X, lat), (_Y, fwd), (_Z, _sines(tau, rng, 0.1, (20, 90)))]
        # held along the arm (top down or up), screen towards the thigh or away, loosely
        base = frames.quat_mul(_qaxis(_Z, -np.pi / 2), _qaxis(_X, -np.pi / 2))
        if rng.random() < 0.5:
            base = frames.quat_mul(base, _qaxis(_Z, np.pi))
        if rng.random() < 0.5:
            base = frames.quat_mul(base, _qaxis(_Y, rng.choice([-0.5, 0.5]) * np.pi))
        base = frames.quat_mul(base, frames.quat_from_rotvec(rng.normal(0.0, 0.2, 3)))
    else:
        raise ValueError(f"unknown placement {placement!r}; expected one of {ALL_PLACEMENTS}")
    off = [_Jet.lift(o) if isinstance(o, _Jet) else _Jet(np.full(n, float(o)), 0.0, 0.0) for o in off]
    return off, dyn, base, side


def _impacts(rng, k, s, phi_wander, f0, amp_ranges, rate: bool):
    """Heel-strike vibration: per axis, harmonics 2..IMPACT_HARMONICS of the (wandering) gait phase.

    Returns one jet per entry of ``amp_ranges`` (the range ``a`` is drawn from, per walker): displacements
    (``rate=False``; acceleration amplitude ``a decay^(n-2)``) or angles (``rate=True``; angular-rate amplitude
    ``a decay^(n-2)``), scaled by ``k (0.7 + 0.3 s)`` so they vanish at standstill. ``f0`` is the walker's
    nominal step frequency (the amplitudes hold at ``f0`` and scale as ``(f/f0)^2``, rates as ``f/f0``).
    """
    out = []
    harmonics = np.arange(2, IMPACT_HARMONICS + 1)
    scale = k * (0.7 + 0.3 * s)
    for amp_range in amp_ranges:
        a = rng.uniform(*amp_range)
        phases = rng.uniform(0.0, 2.0 * np.pi, harmonics.shape[0])
        total = None
        for n, ph in zip(harmonics, phases):
            w = 2.0 * np.pi * f0 * n
            c = a * IMPACT_DECAY ** (n - 2) / (w if rate else w * w)
            term = c * (float(n) * phi_wander + ph).cos()
            total = term if total is None else total + term
        out.append(scale * total)
    return out

# --------------------------------------------------------------------------- public API


def check_simulation_size(minutes: float, sequences: int = 1, rate_hz: float = 200) -> None:
    """ValueError unless 0 < minutes <= MAX_MINUTES, 1 <= sequences <= MAX_SEQUENCES, 0 < rate_hz <= MAX_RATE_HZ."""
    if isinstance(minutes, bool) or not isinstance(minutes, (int, float)) or not 0 < minutes <= MAX_MINUTES:
        raise ValueError(f"minutes must be in (0, {MAX_MINUTES:g}] (one sequence is simulated in memory, "
                         f"~15 MB per minute), got {minutes!r}")
    if isinstance(sequences, bool) or not isinstance(sequences, int) or not 1 <= sequences <= MAX_SEQUENCES:
        raise ValueError(f"sequences must be an integer in [1, {MAX_SEQUENCES}], got {sequences!r}")
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not 0 < rate_hz <= MAX_RATE_HZ:
        raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}], got {rate_hz!r}")


def simulate_sequence(seed, minutes: float, rate_hz: float = 200, *, noise: bool = True,
                      placement: Optional[str] = None, imu: Optional[dict] = None, gait: str = "walk") -> dict:
    """Simulate one walk with a phone; returns RoNIN-layout arrays, ``info`` and ``truth``.

    Keys ``ts`` (N,), ``gyro_uncalib`` (N,3), ``acce`` (N,3), ``game_rv`` (N,4),
    ``tango_pos`` (N,3), ``tango_ori`` (N,4) -- exactly the arguments of
    :func:`tinyio_runtime.ronin.write_sequence` -- plus ``info`` (dict) and
    ``truth`` (dict of noise-free float64 arrays: ``phone_pos``/``phone_vel``/
    ``phone_acc`` world (N,3), ``body_pos``/``body_vel`` (torso, world),
    ``speed`` (N,) walker speed, ``heading`` (N,), ``ori`` (N,4) true
    orientation, ``gyro`` (N,3) true body rate, ``accel`` (N,3) true specific
    force (device frame), ``step_freq`` (N,) Hz).

    ``noise=False`` gives ideal sensors (no bias, noise, scale error or
    game_rv drift; a constant game_rv yaw offset remains) on the *same*
    trajectory. ``placement`` is one of :data:`ALL_PLACEMENTS` (random among
    :data:`PLACEMENTS` if None); ``gait`` one of :data:`GAITS` (``run``: the
    same walker model at running speeds, :data:`RUN_SPEED`); ``imu``
    overrides entries of :data:`PHONE_IMU`. Deterministic for a seed (an int
    or a sequence of ints).
    """
    check_simulation_size(minutes, rate_hz=rate_hz)
    cfg = dict(PHONE_IMU)
    if imu:
        unknown = set(imu) - set(cfg)
        if unknown:
            raise ValueError(f"unknown imu parameters: {sorted(unknown)}")
        cfg.update(imu)
    ss = np.random.SeedSequence(seed)
    traj_ss, sens_ss = ss.spawn(2)
    rng = np.random.default_rng(traj_ss)
    srng = np.random.default_rng(sens_ss)

    h = 1.0 / float(rate_hz)
    n = int(round(minutes * 60.0 * rate_hz))
    if n < 2:
        raise ValueError("sequence too short")
    tau = np.arange(n) * h
    duration = tau[-1]
    t0 = float(np.round(rng.uniform(10.0, 1000.0), 3))

    if placement is None:
        placement = PLACEMENTS[int(rng.integers(len(PLACEMENTS)))]
    elif placement not in ALL_PLACEMENTS:
        raise ValueError(f"unknown placement {placement!r}; expected one of {ALL_PLACEMENTS}")
    if gait not in GAITS:
        raise ValueError(f"unknown gait {gait!r}; expected one of {tuple(GAITS)}")

    # walker: speed and heading
    s = _ramps(tau, *_speed_schedule(rng, duration, GAITS[gait])) * (1.0 + _sines(tau, rng, 0.02, (10, 40), 2))
    psi = rng.uniform(-np.pi, np.pi) + _ramps(tau, *_heading_schedule(rng, duration)) \
        + _sines(tau, rng, 0.05, (6, 30))
    cpsi, spsi = psi.cos(), psi.sin()
    p0 = rng.uniform(-5.0, 5.0, 2)
    bx = _integrate(s * cpsi, h, p0[0])
    by = _integrate(s * spsi, h, p0[1])

    # gait
    cadence = rng.uniform(*STEP_FREQ["cadence"])
    if gait == "run":
        step_freq = cadence * (RUN_STEP_FREQ["at_1.8"] + (s - 1.8) * RUN_STEP_FREQ["per_ms"])
    else:
        step_freq = cadence * (STEP_FREQ["at_0.4"] + (s - 0.4) * STEP_FREQ["per_ms"])
    phi = _integrate(2.0 * np.pi * step_freq, h, rng.uniform(0.0, 2.0 * np.pi))
    c2 = 0.25**2
    k = s.apply(lambda x: x * x / (x * x + c2),
                lambda x: 2.0 * c2 * x / (x * x + c2) ** 2,
                lambda x: 2.0 * c2 * (c2 - 3.0 * x * x) / (x * x + c2) ** 3)
    c_w = 1.0 / (2.0 * np.pi) ** 2
    inv_w2 = step_freq.apply(lambda f: c_w / (f * f), lambda f: -2.0 * c_w / f**3, lambda f: 6.0 * c_w / f**4)
    bounce_a = rng.uniform(0.015, 0.025)
    surge_a, sway_a = rng.uniform(*GAIT_ACCEL["surge"]), rng.uniform(*GAIT_ACCEL["sway"])
    bounce = k * (0.6 + 0.4 * s) * bounce_a * (phi.cos() + 0.1 * (2.0 * phi + rng.uniform(0, 6.3)).cos())
    # The forward surge is phase-locked to the vertical bounce (as heel strike locks them in real gait),
    # with a small per-walker jitter: this is what makes the walking direction observable in a window.
    horiz = k * (0.75 + 0.25 * s) * inv_w2
    surge = horiz * surge_a * (phi + SURGE_PHASE + rng.normal(0.0, 0.25)).sin()
    sway = horiz * (4.0 * sway_a) * (0.5 * phi + rng.uniform(0, 6.3)).sin()  # stride: omega / 2
    torso_yaw = k * rng.uniform(*TORSO_YAW) * (0.5 * phi + _locked_phase(rng)).sin()
    torso = [
        bx + cpsi * surge - spsi * sway,
        by + spsi * surge + cpsi * sway,
        rng.uniform(1.2, 1.45) + bounce,
    ]

    # phone
    off, dyn, base, side = _placement_model(placement, rng, tau, s, k, phi, inv_w2)
    f0 = cadence * (RUN_STEP_FREQ["at_1.8"] + 0.7 * RUN_STEP_FREQ["per_ms"] if gait == "run"  # at 2.5 m/s
                    else STEP_FREQ["at_0.4"] + 0.8 * STEP_FREQ["per_ms"])  # the step frequency at 1.2 m/s
    phi_w = phi + _sines(tau, rng, IMPACT["phase_wander"], (2.0, 8.0))
    i_v, i_f, i_l = _impacts(rng, k, s, phi_w, f0, [IMPACT["vertical"]] + [IMPACT["horizontal"]] * 2, rate=False)
    phone = [
        torso[0] + cpsi * (off[0] + i_f) - spsi * (off[1] + i_l),
        torso[1] + spsi * (off[0] + i_f) + cpsi * (off[1] + i_l),
        torso[2] + off[2] + i_v,
    ]
    shake = _impacts(rng, k, s, phi_w, f0, [IMPACT["rate"]] * 3, rate=True)
    dyn = [(_Z, torso_yaw)] + list(dyn) + [(_X, shake[0]), (_Y, shake[1]), (_Z, shake[2])]
    factors = [_axis_factor(_Z, psi)] + [_axis_factor(ax, ang) for ax, ang in dyn] + [(np.asarray(base), None)]
    q_true, omega = _chain(factors, n)
    q_true = q_true / np.linalg.norm(q_true, axis=1, keepdims=True)

    pos = np.stack([p.v for p in phone], axis=1)
    vel = np.stack([p.d1 for p in phone], axis=1)
    acc = np.stack([p.d2 for p in phone], axis=1)
    f_dev = frames.quat_rotate(frames.quat_conj(q_true), acc + np.array([0.0, 0.0, GRAVITY]))

    # sensors (always drawn, so noise=False keeps the same random streams)
    on = 1.0 if noise else 0.0
    sq = np.sqrt(h)
    g_bias = on * srng.normal(0.0, cfg["gyro_bias"], 3)
    g_rw = on * np.cumsum(srng.normal(0.0, cfg["gyro_bias_rw"] * sq, (n, 3)), axis=0)
    g_white = on * srng.normal(0.0, cfg["gyro_noise"], (n, 3))
    a_bias = on * srng.normal(0.0, cfg["accel_bias"], 3)
    a_scale = 1.0 + on * srng.normal(0.0, cfg["accel_scale"], 3)
    a_rw = on * np.cumsum(srng.normal(0.0, cfg["accel_bias_rw"] * sq, (n, 3)), axis=0)
    a_white = on * srng.normal(0.0, cfg["accel_noise"], (n, 3))
    yaw0 = srng.uniform(-np.pi, np.pi)
    yaw_rate = on * srng.normal(0.0, cfg["yaw_drift_rate"])
    yaw_rw = on * np.cumsum(srng.normal(0.0, cfg["yaw_drift_rw"] * sq, n))

    gyro_uncalib = omega + g_bias + g_rw + g_white
    acce = (f_dev + a_rw + a_white) / a_scale + a_bias
    game_rv = frames.quat_mul(frames.yaw_quat(yaw0 + yaw_rate * tau + yaw_rw), q_true)

    tango_pos = np.stack([p.v for p in torso], axis=1)
    info = {
        "simulated": True,
        "simulator": "tinyio_export.data.simulate",
        "device": "simulated-phone",
        "placement": placement,
        "gait": gait,
        "side": "right" if side > 0 else "left",
        "seed": seed if isinstance(seed, (int, np.integer)) else [int(x) for x in np.atleast_1d(seed)],
        "noise": bool(noise),
        "rate_hz": float(rate_hz),
        "minutes": float(minutes),
        "imu_init_gyro_bias": g_bias.tolist(),
        "imu_acce_scale": a_scale.tolist(),
        "imu_acce_bias": a_bias.tolist(),
        "start_calibration": [1.0, 0.0, 0.0, 0.0],
        "start_frame": 0,
    }
    if isinstance(info["seed"], np.integer):
        info["seed"] = int(info["seed"])
    truth = {
        "phone_pos": pos,
        "phone_vel": vel,
        "phone_acc": acc,
        "body_pos": tango_pos,
        "body_vel": np.stack([p.d1 for p in torso], axis=1),
        "speed": np.asarray(s.v),
        "heading": np.asarray(psi.v),
        "ori": q_true,
        "gyro": omega,
        "accel": f_dev,
        "step_freq": np.asarray(step_freq.v),
    }
    return {
        "ts": t0 + tau,
        "gyro_uncalib": gyro_uncalib,
        "acce": acce,
        "game_rv": game_rv,
        "tango_pos": tango_pos,
        "tango_ori": q_true.copy(),
        "info": info,
        "truth": truth,
    }


def sequence_seed(seed: int, index: int) -> int:
    """Seed of sequence ``index`` in a dataset generated with ``seed`` (from ``SeedSequence([seed, index])``)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def simulate_dataset(out_dir, sequences: int, minutes: float, seed: int,
                     progress: Optional[Callable[[int, int], None]] = None, *,
                     rate_hz: float = 200, noise: bool = True, placements: tuple = PLACEMENTS,
                     gaits: tuple = ("walk",)) -> list:
    """Write ``sequences`` simulated sequences to ``out_dir/seq_000``, ``seq_001``, ...; returns their paths.

    Sequence ``i`` uses seed :func:`sequence_seed(seed, i) <sequence_seed>`;
    placements cycle through ``placements`` (default :data:`PLACEMENTS`,
    starting at ``seed % len(placements)``) so every placement is represented,
    and each full cycle takes the next of ``gaits`` (default walking only). Each folder is written atomically
    (existing ones are replaced). ``progress(i, n)`` is called after each
    sequence with ``i`` = number of sequences written so far (1..n).
    """

    check_simulation_size(minutes, sequences, rate_hz)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    out = Path(out_dir)
    n = int(sequences)
    with guarded_output(out, directory=True, in_place=True, stale=SEQUENCE_STAGING, stale_in=out,
                        needed_bytes=_needed_bytes(n, minutes, rate_hz)):
        out.mkdir(parents=True, exist_ok=True)
        return _simulate_into(out, n, minutes, seed, progress, rate_hz=rate_hz, noise=noise,
                              placements=tuple(placements), gaits=tuple(gaits))


# What a killed write_sequence leaves in the dataset folder (removed by the next run, under its lock), and the
# disk a sequence takes: 1.73 MB per minute at 200 Hz measured (the bundled held-out split), 2 with a margin.
SEQUENCE_STAGING = (".seq_*.tmp-*", ".seq_*.old-*")
BYTES_PER_SEQUENCE_MINUTE = 2 * 2 ** 20


def _needed_bytes(sequences: int, minutes: float, rate_hz: float) -> int:
    """Disk the dataset will take (0 when the arguments are not finite: the simulator refuses those itself)."""
    total = BYTES_PER_SEQUENCE_MINUTE * max(sequences, 0) * float(minutes) * float(rate_hz) / 200
    return int(total) if np.isfinite(total) and total > 0 else 0


def _simulate_into(out: Path, n: int, minutes: float, seed: int, progress: Optional[Callable[[int, int], None]], *,
                   rate_hz: float, noise: bool, placements: tuple = PLACEMENTS,
                   gaits: tuple = ("walk",)) -> list:
    paths = []
    for i in range(n):
        k = int(seed) + i
        sim = simulate_sequence(sequence_seed(seed, i), minutes, rate_hz, noise=noise,
                                placement=placements[k % len(placements)],
                                gait=gaits[(k // len(placements)) % len(gaits)])
        info = dict(sim["info"], dataset_seed=int(seed), index=i)
        paths.append(write_sequence(out / f"seq_{i:03d}", info=info, **{key: sim[key] for key in SEQUENCE_KEYS}))
        if progress is not None:
            progress(i + 1, n)
    return paths
