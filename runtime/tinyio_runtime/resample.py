"""Streaming resampler onto the model's uniform sample grid.

Phones deliver IMU samples at 50-500 Hz with jittered timestamps; the model
wants a uniform grid (200 Hz).  The grid of a stream starts at its first
sample time ``t0``: grid point ``k`` is at ``t0 + k / rate``.  Grid point
``g`` lying in ``(t_prev, t_cur]`` between two consecutive input samples is

* gyro / accel: linear interpolation ``v_prev + u * (v_cur - v_prev)``,
  ``u = (g - t_prev) / (t_cur - t_prev)``;
* game rotation vector: slerp along the shorter arc (nlerp when the two
  quaternions are within ``SLERP_DOT_THRESHOLD``, i.e. < 3.6 deg apart, where
  the two differ by < 1e-6 rad), renormalised.  Input quaternions are
  normalised on arrival.

A grid point up to ``SNAP`` grid intervals (0.1 %, 5 us at 200 Hz) after a
sample is taken at that sample (``u`` clamped to 1), so on-grid input whose
timestamps carry float rounding does not lag by one sample.  Grid point 0 is
the first sample itself.  Values are in the input (device)
frame; rotating into the model frame is the reckoner's job.

:meth:`StreamResampler.push` (one sample, Python floats) and
:meth:`StreamResampler.push_many` (numpy arrays) perform the same IEEE
operations in the same order, so the output is bit-identical however the input
is chunked.  (Transcendental functions are only ever evaluated through the same
numpy ufuncs, whose per-element results do not depend on array length.)

Times are handled relative to ``t0`` so large epoch timestamps keep their
resolution.
"""

from __future__ import annotations

import math
from typing import List, Tuple

import numpy as np

SLERP_DOT_THRESHOLD = 0.9995
SNAP = 1e-3  # grid intervals

_arccos = np.arccos
_sin = np.sin


def grid_count(tr: float, rate: float) -> int:
    """Number of grid points ``k >= 0`` with ``k / rate <= tr`` (call with ``tr + snap``)."""
    if not tr >= 0.0:
        return 0
    k = math.floor(tr * rate)
    while (k + 1) / rate <= tr:
        k += 1
    while k > 0 and k / rate > tr:
        k -= 1
    return k + 1


def _slerp_weights_scalar(d: float, u: float) -> Tuple[float, float]:
    # d >= 0 here, d <= SLERP_DOT_THRESHOLD: evaluated with numpy ufuncs on
    # length-1 arrays so the result is the same as in the vectorised path.
    th = _arccos(np.array([d]))
    st = _sin(th)
    c0 = (_sin((1.0 - u) * th) / st)[0]
    c1 = (_sin(u * th) / st)[0]
    return float(c0), float(c1)


def slerp_arrays(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Vectorised shortest-arc slerp of unit quaternions ``(n,4)`` with weights ``u`` ``(n,)``.

    Same operation order as the scalar path in :class:`StreamResampler`; output renormalised.
    """
    w0, x0, y0, z0 = q0[:, 0], q0[:, 1], q0[:, 2], q0[:, 3]
    d = w0 * q1[:, 0] + x0 * q1[:, 1] + y0 * q1[:, 2] + z0 * q1[:, 3]
    neg = d < 0.0
    if neg.any():
        q1 = np.where(neg[:, None], -q1, q1)
        d = np.where(neg, -d, d)
    small = d > SLERP_DOT_THRESHOLD
    c0 = 1.0 - u
    c1 = u
    if not small.all():
        big = ~small
        db, ub = d[big], u[big]
        th = _arccos(db)
        st = _sin(th)
        c0 = c0.copy()
        c1 = c1.copy()
        c0[big] = _sin((1.0 - ub) * th) / st
        c1[big] = _sin(ub * th) / st
    w = w0 * c0 + q1[:, 0] * c1
    x = x0 * c0 + q1[:, 1] * c1
    y = y0 * c0 + q1[:, 2] * c1
    z = z0 * c0 + q1[:, 3] * c1
    n = np.sqrt(w * w + x * x + y * y + z * z)
    return np.stack([w / n, x / n, y / n, z / n], axis=1)


class StreamResampler:
    """Resample a (validated) IMU stream onto a uniform grid at ``rate_hz``.

    Input must have strictly increasing timestamps and finite values with
    non-zero quaternions (the reckoner validates before resampling; a
    non-increasing timestamp raises ``ValueError`` here).  A sample whose time
    relative to ``t0`` rounds to the previous one is skipped and counted in
    :attr:`skipped`.
    """

    def __init__(self, rate_hz: float):
        rate_hz = float(rate_hz)
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.rate = rate_hz
        self.snap = SNAP / rate_hz
        self.reset()

    def reset(self) -> None:
        """Forget everything; the next sample starts a new grid."""
        self.t0 = None  # absolute time of grid point 0
        self.next_k = 0  # index of the next grid point to emit
        self.skipped = 0
        self._t_last = -math.inf  # last absolute input time
        self._prev = None  # (tr, gx, gy, gz, ax, ay, az, qw, qx, qy, qz), q normalised

    @property
    def started(self) -> bool:
        return self.t0 is not None

    @property
    def count(self) -> int:
        """Grid points emitted since the grid started."""
        return self.next_k

    # ------------------------------------------------------------------ scalar
    def push(self, t, gx, gy, gz, ax, ay, az, qw, qx, qy, qz) -> List[tuple]:
        """Feed one sample (floats); returns the grid points it completes as
        tuples ``(t, gx, gy, gz, ax, ay, az, qw, qx, qy, qz)``."""
        if not t > self._t_last:
            raise ValueError(f"timestamps must increase strictly: {t!r} after {self._t_last!r}")
        self._t_last = t
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw = qw / n
        qx = qx / n
        qy = qy / n
        qz = qz / n
        prev = self._prev
        if prev is None:
            self.t0 = t
            self._prev = (0.0, gx, gy, gz, ax, ay, az, qw, qx, qy, qz)
            self.next_k = 1
            return [(t + 0.0 / self.rate, gx, gy, gz, ax, ay, az, qw, qx, qy, qz)]
        t0 = self.t0
        tr = t - t0
        ptr = prev[0]
        if not tr > ptr:
            self.skipped += 1
            return []
        rate = self.rate
        k = self.next_k
        g = k / rate
        trs = tr + self.snap
        if g > trs:
            self._prev = (tr, gx, gy, gz, ax, ay, az, qw, qx, qy, qz)
            return []
        _, pgx, pgy, pgz, pax, pay, paz, pw, px, py, pz = prev
        # quaternion hemisphere and slerp regime depend only on the pair
        d = pw * qw + px * qx + py * qy + pz * qz
        if d < 0.0:
            cw, cx, cy, cz, d = -qw, -qx, -qy, -qz, -d
        else:
            cw, cx, cy, cz = qw, qx, qy, qz
        small = d > SLERP_DOT_THRESHOLD
        dt = tr - ptr
        dgx, dgy, dgz = gx - pgx, gy - pgy, gz - pgz
        dax, day, daz = ax - pax, ay - pay, az - paz
        out = []
        while g <= trs:
            u = (g - ptr) / dt
            if u > 1.0:
                u = 1.0
            if small:
                c0 = 1.0 - u
                c1 = u
            else:
                c0, c1 = _slerp_weights_scalar(d, u)
            w = pw * c0 + cw * c1
            x = px * c0 + cx * c1
            y = py * c0 + cy * c1
            z = pz * c0 + cz * c1
            nn = math.sqrt(w * w + x * x + y * y + z * z)
            out.append((t0 + g,
                        pgx + u * dgx, pgy + u * dgy, pgz + u * dgz,
                        pax + u * dax, pay + u * day, paz + u * daz,
                        w / nn, x / nn, y / nn, z / nn))
            k += 1
            g = k / rate
        self.next_k = k
        self._prev = (tr, gx, gy, gz, ax, ay, az, qw, qx, qy, qz)
        return out

    # ------------------------------------------------------------------ arrays
    def push_many(self, t, gyro, accel, q):
        """Feed arrays ``t (m,)``, ``gyro (m,3)``, ``accel (m,3)``, ``q (m,4)``.

        Returns ``(t_grid (n,), gyro (n,3), accel (n,3), q (n,4))`` float64 for
        the grid points completed, bit-identical to feeding the samples one by
        one through :meth:`push`.
        """
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        m = t.shape[0]
        gyro = np.asarray(gyro, dtype=np.float64).reshape(m, 3)
        accel = np.asarray(accel, dtype=np.float64).reshape(m, 3)
        q = np.asarray(q, dtype=np.float64).reshape(m, 4)
        if m == 0:
            return _empty_grid()
        if not t[0] > self._t_last or (m > 1 and not np.all(t[1:] > t[:-1])):
            raise ValueError("timestamps must increase strictly")
        self._t_last = float(t[-1])
        nrm = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3])
        qn = q / nrm[:, None]
        pieces = []
        start = 0
        if self._prev is None:
            t0 = float(t[0])
            self.t0 = t0
            self._prev = (0.0,) + tuple(gyro[0].tolist()) + tuple(accel[0].tolist()) + tuple(qn[0].tolist())
            self.next_k = 1
            pieces.append((np.array([t0 + 0.0 / self.rate]), gyro[:1].copy(), accel[:1].copy(), qn[:1].copy()))
            start = 1
        if start < m:
            tr = t[start:] - self.t0
            prev = self._prev
            # drop samples whose relative time does not advance (rounding only)
            keep = np.empty(tr.shape[0], bool)
            keep[0] = tr[0] > prev[0]
            keep[1:] = tr[1:] > tr[:-1]
            if not keep.all():
                self.skipped += int((~keep).sum())
                sel = np.flatnonzero(keep) + start
                tr = tr[keep]
            else:
                sel = slice(start, m)
            if tr.shape[0]:
                T = np.empty(tr.shape[0] + 1)
                T[0] = prev[0]
                T[1:] = tr
                V = np.empty((tr.shape[0] + 1, 10))
                V[0] = prev[1:]
                V[1:, 0:3] = gyro[sel]
                V[1:, 3:6] = accel[sel]
                V[1:, 6:10] = qn[sel]
                Ts = T + self.snap
                n_end = grid_count(float(Ts[-1]), self.rate)
                if n_end > self.next_k:
                    ks = np.arange(self.next_k, n_end)
                    g = ks / self.rate
                    j = np.searchsorted(Ts, g, side="left")
                    lo = j - 1
                    tlo = T[lo]
                    u = np.minimum((g - tlo) / (T[j] - tlo), 1.0)
                    V0 = V[lo]
                    V1 = V[j]
                    lin = V0[:, 0:6] + u[:, None] * (V1[:, 0:6] - V0[:, 0:6])
                    qg = slerp_arrays(V0[:, 6:10], V1[:, 6:10], u)
                    pieces.append((self.t0 + g, lin[:, 0:3], lin[:, 3:6], qg))
                    self.next_k = n_end
                self._prev = (float(T[-1]),) + tuple(V[-1].tolist())
        if not pieces:
            return _empty_grid()
        if len(pieces) == 1:
            return pieces[0]
        return tuple(np.concatenate(p) for p in zip(*pieces))


def _empty_grid():
    return (np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)))


def resample(t, gyro, accel, game_rv, rate_hz: float = 200.0):
    """Resample whole arrays (one segment, validated input) onto the grid;
    same result as streaming them through :class:`StreamResampler`."""
    return StreamResampler(rate_hz).push_many(t, gyro, accel, game_rv)


# ---------------------------------------------------------------- one timeline from several sensor streams
def bracket(t_src: np.ndarray, t_query: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices ``lo``, ``hi`` of the (sorted, distinct) source times around each query time and the weight
    ``u`` in [0, 1]: ``hi`` is the first source time >= the query (clipped to ``[1, n - 1]``), ``lo = hi - 1``."""
    hi = np.clip(np.searchsorted(t_src, t_query, side="left"), 1, t_src.shape[0] - 1)
    lo = hi - 1
    span = t_src[hi] - t_src[lo]
    u = np.clip((t_query - t_src[lo]) / span, 0.0, 1.0)
    return lo, hi, u


def within_spans(t: np.ndarray, *sources: np.ndarray) -> np.ndarray:
    """True where ``t`` lies inside the span (first to last time) of every source time array."""
    inside = np.ones(t.shape[0], bool)
    for t_src in sources:
        inside &= (t >= t_src[0]) & (t <= t_src[-1])
    return inside


def onto_timeline(t: np.ndarray, sources, max_gap_s: float) -> Tuple[list, np.ndarray]:
    """Each source ``(t_src, values, is_quaternion)`` at the times ``t`` (all inside every source's span:
    :func:`within_spans`): values linearly interpolated, quaternions slerped (:func:`slerp_arrays`).

    Returns ``([values at t, ...], ok)``: ``ok`` is False where a bracketing interval of any source is longer
    than ``max_gap_s`` (there is nothing to interpolate from; the caller drops those samples).
    """
    out, ok = [], np.ones(t.shape[0], bool)
    for t_src, values, is_quaternion in sources:
        lo, hi, u = bracket(t_src, t)
        if is_quaternion:
            out.append(slerp_arrays(values[lo], values[hi], u))
        else:
            out.append(values[lo] + u[:, None] * (values[hi] - values[lo]))
        ok &= (t_src[hi] - t_src[lo]) <= max_gap_s
    return out, ok


def sorted_unique(t: np.ndarray, values: np.ndarray) -> Tuple[np.ndarray, np.ndarray, int]:
    """One stream sorted by time (stable), the first sample of each repeated time stamp kept, non-finite times
    dropped; and the number of repeats dropped."""
    finite = np.isfinite(t)
    if not finite.all():
        t, values = t[finite], values[finite]
    order = np.argsort(t, kind="stable")
    t, values = t[order], values[order]
    keep = np.ones(t.shape[0], bool)
    keep[1:] = t[1:] != t[:-1]
    return t[keep], values[keep], int(t.shape[0] - np.count_nonzero(keep))
