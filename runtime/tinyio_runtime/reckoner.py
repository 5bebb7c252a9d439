"""Streaming dead reckoning with an exported TinyIO model on ONNX Runtime.

Per accepted IMU sample ``(t, gyro, accel, game_rv)`` (device frame, game_rv a
unit quaternion (w, x, y, z) rotating device -> world):

1. validate (non-finite values, time order, quaternion norm, gaps);
2. resample onto the model's uniform grid (:mod:`tinyio_runtime.resample`);
3. rotate each grid sample into the model frame with ``ori = rotor * game_rv``
   (``rotor`` given, e.g. RoNIN's init rotor, or identity);
4. append it to a one-window ring buffer (float32, preallocated);
5. once the buffer is full, every ``step`` grid samples run the model on the
   window (batch 1) and integrate: ``p_n = p_{n-1} + v_n * step / rate``,
   stamped at the time of the window's last grid sample.  When one
   ``push_many`` call completes several windows they run as one batch (up to
   ``max_batch``), which gives the same bits when the model is batch-invariant
   (checked once when the reckoner is built; otherwise each window runs alone).

:func:`reckon_offline` does the same on whole arrays with all windows in one
batch; both give the same positions (the arithmetic is the same IEEE
operations in the same order; see ``docs/runtime.md``) up to ONNX Runtime
computing a window alone differently from within a batch: it does for models
that reduce over channels (TinyIO's DPAA attention: ReduceMean over axis 1),
~1 float32 ulp on some outputs.  ``match_offline=True`` runs each streaming
inference as a batch of 2 (the window plus a zero window), which makes
streaming bit-identical to :func:`reckon_offline` at some extra inference
cost.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import asdict, dataclass, field
from typing import List, Optional, Tuple

import numpy as np

from .model import ModelInfo, load_session, read_model_info, run_windows
from .resample import StreamResampler

MAX_MAGNITUDE = 1e6  # |(gyro, accel)| above this is not a sensor reading (phones saturate < 200)
RENORM_REPORT_EPS = 1e-6  # |norm-1| above this counts as "renormalised"
MAX_GAP_EVENTS = 10000  # gap events kept with their times (all are counted)
_CHUNK = 8192  # push_many resamples in chunks of this many input samples

_MAX_SS = MAX_MAGNITUDE * MAX_MAGNITUDE
_EMPTY = np.zeros((0, 3))
_EMPTY.flags.writeable = False


@dataclass
class ReckonerStats:
    """Counters of everything the reckoner did with its input.

    Every input sample is either accepted or counted under exactly one
    ``dropped_*`` reason, checked in this order: non-finite value, value out
    of range (norm of the 6 gyro/accel values > 1e6), quaternion norm outside
    tolerance, timestamp not increasing (backwards / repeat).
    """

    samples_in: int = 0
    samples_accepted: int = 0
    dropped_nonfinite: int = 0
    dropped_out_of_range: int = 0
    dropped_bad_quat: int = 0
    dropped_time_backwards: int = 0
    dropped_time_repeat: int = 0
    quat_renormalized: int = 0  # accepted with |norm - 1| > 1e-6 (all are renormalised)
    gaps: int = 0  # gaps longer than max_gap_s: the window buffer restarted
    gap_events: List[Tuple[float, float]] = field(default_factory=list)  # (t_before, t_after)
    segments: int = 0  # grid starts (1 + gaps once data arrived)
    resampled: int = 0  # grid samples produced
    inferences: int = 0
    nonfinite_velocity: int = 0  # model outputs that were not finite (not integrated)
    estimates: int = 0
    inference_seconds: float = 0.0  # wall time inside ONNX Runtime (streaming only)
    inference_calls: int = 0  # ONNX Runtime calls (fewer than inferences when push_many batches windows)

    @property
    def dropped(self) -> int:
        return (self.dropped_nonfinite + self.dropped_out_of_range + self.dropped_bad_quat
                + self.dropped_time_backwards + self.dropped_time_repeat)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["gap_events"] = [list(e) for e in self.gap_events]
        d["dropped"] = self.dropped
        return d

    def summary(self) -> str:
        parts = [f"{self.samples_accepted}/{self.samples_in} samples accepted"]
        for name in (
            "dropped_nonfinite",
            "dropped_out_of_range",
            "dropped_bad_quat",
            "dropped_time_backwards",
            "dropped_time_repeat",
            "quat_renormalized",
            "nonfinite_velocity",
        ):
            v = getattr(self, name)
            if v:
                parts.append(f"{name.replace('_', ' ')}: {v}")
        if self.gaps:
            ev = ", ".join(f"{a:.3f}->{b:.3f}s" for a, b in self.gap_events[:5])
            more = " ..." if self.gaps > 5 else ""
            parts.append(f"gaps: {self.gaps} ({ev}{more})")
        parts.append(f"{self.estimates} estimates")
        return "; ".join(parts)


def _normalize_rotor(rotor) -> Optional[Tuple[float, float, float, float]]:
    if rotor is None:
        return None
    r = np.asarray(rotor, dtype=np.float64)
    if r.shape != (4,) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotor must be a finite quaternion (w, x, y, z) of shape (4,), got {r!r}")
    n = float(np.sqrt(np.sum(r * r)))
    if n < 1e-12:
        raise ValueError("rotor quaternion has zero norm")
    r = r / n
    if r[0] == 1.0 and r[1] == 0.0 and r[2] == 0.0 and r[3] == 0.0:
        return None  # identity: skipping the product gives bit-identical results
    return tuple(float(v) for v in r)


def _rotation_terms(ow, ox, oy, oz):
    """The rotation matrix of a unit quaternion, row by row; scalars or arrays alike.

    One function for the per-sample and the array path, so both do the same float operations in the
    same order (push and push_many agree bit for bit).
    """
    xx = ox * ox
    yy = oy * oy
    zz = oz * oz
    xy = ox * oy
    xz = ox * oz
    yz = oy * oz
    wx = ow * ox
    wy = ow * oy
    wz = ow * oz
    r00 = 1.0 - 2.0 * (yy + zz)
    r01 = 2.0 * (xy - wz)
    r02 = 2.0 * (xz + wy)
    r10 = 2.0 * (xy + wz)
    r11 = 1.0 - 2.0 * (xx + zz)
    r12 = 2.0 * (yz - wx)
    r20 = 2.0 * (xz - wy)
    r21 = 2.0 * (yz + wx)
    r22 = 1.0 - 2.0 * (xx + yy)
    return r00, r01, r02, r10, r11, r12, r20, r21, r22


def to_model_frame(rotor, gyro, accel, q) -> np.ndarray:
    """Rotate device-frame ``gyro``, ``accel`` ``(n,3)`` by ``ori = rotor * q``
    (``q`` unit ``(n,4)`` w,x,y,z; ``rotor`` a normalised 4-tuple or None for
    identity).  Returns ``(n,6)`` float64 in the model's channel order.

    Same operation order as the per-sample path of :class:`DeadReckoner`.
    """
    qw, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    if rotor is not None:
        rw, rx, ry, rz = rotor
        ow = rw * qw - rx * qx - ry * qy - rz * qz
        ox = rw * qx + rx * qw + ry * qz - rz * qy
        oy = rw * qy - rx * qz + ry * qw + rz * qx
        oz = rw * qz + rx * qy - ry * qx + rz * qw
    else:
        ow, ox, oy, oz = qw, qx, qy, qz
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation_terms(ow, ox, oy, oz)
    out = np.empty((q.shape[0], 6))
    for off, v in ((0, gyro), (3, accel)):
        vx, vy, vz = v[:, 0], v[:, 1], v[:, 2]
        out[:, off] = r00 * vx + r01 * vy + r02 * vz
        out[:, off + 1] = r10 * vx + r11 * vy + r12 * vz
        out[:, off + 2] = r20 * vx + r21 * vy + r22 * vz
    return out


def _check_arrays(t, gyro, accel, game_rv):
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t must be 1-D (m,), got shape {t.shape}")
    m = t.shape[0]
    arrs = []
    for name, a, k in (("gyro", gyro, 3), ("accel", accel, 3), ("game_rv", game_rv, 4)):
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (m, k):
            raise ValueError(f"{name} must have shape ({m}, {k}) to match t, got {a.shape}")
        arrs.append(a)
    return (t, *arrs)


def _validate(t, gyro, accel, q, t_last, tol, max_gap, stats):
    """Vectorised acceptance, identical decisions to DeadReckoner.push.

    Returns (accepted indices, gap flags per accepted sample, previous accepted time per accepted sample).
    """
    m = t.shape[0]
    finite = np.isfinite(t) & np.isfinite(gyro).all(axis=1) & np.isfinite(accel).all(axis=1) \
        & np.isfinite(q).all(axis=1)
    q0, q1, q2, q3 = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    g0, g1, g2, a0, a1, a2 = gyro[:, 0], gyro[:, 1], gyro[:, 2], accel[:, 0], accel[:, 1], accel[:, 2]
    with np.errstate(invalid="ignore", over="ignore"):
        ss = g0 * g0 + g1 * g1 + g2 * g2 + a0 * a0 + a1 * a1 + a2 * a2
        in_range = finite & (ss <= MAX_MAGNITUDE * MAX_MAGNITUDE)
        dn = np.abs(np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3) - 1.0)
        quat_ok = in_range & (dn <= tol)
        tv = np.where(quat_ok, t, -np.inf)
        cm = np.maximum.accumulate(tv)
        prevmax = np.empty(m)
        prevmax[0] = t_last
        prevmax[1:] = np.maximum(cm[:-1], t_last)
        acc = quat_ok & (t > prevmax)
    stats.samples_in += m
    stats.dropped_nonfinite += int(m - np.count_nonzero(finite))
    stats.dropped_out_of_range += int(np.count_nonzero(finite & ~in_range))
    stats.dropped_bad_quat += int(np.count_nonzero(in_range & ~quat_ok))
    stats.dropped_time_repeat += int(np.count_nonzero(quat_ok & (t == prevmax)))
    stats.dropped_time_backwards += int(np.count_nonzero(quat_ok & (t < prevmax)))
    idx = np.flatnonzero(acc)
    stats.samples_accepted += int(idx.shape[0])
    stats.quat_renormalized += int(np.count_nonzero(dn[idx] > RENORM_REPORT_EPS))
    ta = t[idx]
    prev = np.empty(idx.shape[0])
    if idx.shape[0]:
        prev[0] = t_last
        prev[1:] = ta[:-1]
    gap = (ta - prev) > max_gap
    if idx.shape[0] and t_last == -math.inf:
        gap[0] = False
    return idx, gap, prev


class DeadReckoner:
    """Streaming dead-reckoner.

    ``push(t, gyro, accel, game_rv)`` feeds one sample, ``push_many`` arrays;
    both return the new position estimates ``(k, 3)`` rows ``(t, x, y)``
    produced by that call.  Bad input is dropped and counted in :attr:`stats`
    (only wrong shapes raise ``ValueError``).

    ``window``/``step``/``sample_rate_hz`` default to the model's metadata;
    a model without metadata needs them passed explicitly.

    ``match_offline=True``: run each inference as a batch of 2 (window + zero
    window) so ONNX Runtime uses the same kernels as the batched
    :func:`reckon_offline` (bit-identical results; ~10-25 % more inference
    time for TinyIO on x86).  No effect on fixed-batch models.

    ``max_batch``: when one ``push_many`` call completes several windows (a
    phone delivering its sensor FIFO, a replayed file), up to this many run in
    one ONNX Runtime call, which costs less per window than one call each.
    Used only if the model gives the same bits for a window alone and inside a
    batch (checked on random windows when the reckoner is built;
    :attr:`batches_windows` says whether it does), so ``push_many`` still
    equals ``push`` sample by sample.  ``max_batch=1`` turns it off.
    """

    def __init__(self, model_path, *, step: Optional[int] = None, providers=None, threads: int = 1,
                 window: Optional[int] = None, sample_rate_hz: Optional[float] = None, rotor=None,
                 max_gap_s: float = 0.5, quat_norm_tol: float = 0.1, origin=(0.0, 0.0),
                 match_offline: bool = False, max_batch: int = 32):
        self.session = load_session(model_path, providers=providers, threads=threads)
        self.info: ModelInfo = read_model_info(self.session, window=window, step=step,
                                               sample_rate_hz=sample_rate_hz)
        self.model_path = str(model_path)
        self.window = self.info.window
        self.step = self.info.step
        self.rate = self.info.sample_rate_hz
        self.step_seconds = self.step / self.rate
        self.max_gap_s = float(max_gap_s)
        self.quat_norm_tol = float(quat_norm_tol)
        if not self.max_gap_s > 0:
            raise ValueError("max_gap_s must be > 0")
        if not 0 < self.quat_norm_tol < 1:
            raise ValueError("quat_norm_tol must be in (0, 1)")
        self.rotor = _normalize_rotor(rotor)
        W = self.window
        self._ring = np.zeros((W, 6), np.float32)
        self._ring_mv = memoryview(self._ring).cast("B").cast("f")  # fast per-element writes (same rounding)
        self.match_offline = bool(match_offline)
        nb = self.info.batch or (2 if self.match_offline else 1)
        self._inp = np.zeros((nb, 6, W), np.float32)
        self._feed = {self.info.input_name: self._inp}
        self._outs = [self.info.output_name]
        if int(max_batch) < 1:
            raise ValueError("max_batch must be >= 1")
        self._max_batch = int(max_batch) if self.info.batch is None else 1
        if self._max_batch > 1 and not self._is_batch_invariant():
            self._max_batch = 1
        self._batch = np.zeros((max(self._max_batch, 2), 6, W), np.float32)  # >= 2 rows for match_offline
        self._batch_stamps: list = []
        self._rs = StreamResampler(self.rate)
        self.reset(origin)

    # ---------------------------------------------------------------- state
    def reset(self, origin=(0.0, 0.0)) -> None:
        """Start a new stream at ``origin``: clears buffers, velocity and stats."""
        ox, oy = (float(v) for v in origin)
        self._x, self._y = ox, oy
        self._vx = self._vy = 0.0
        self._t_est = None
        self._t_last = -math.inf
        self._rs.reset()
        self._ring[:] = 0.0
        self._pos = 0
        self._countdown = self.window
        self._batch_stamps = []
        self._stats = ReckonerStats()

    @property
    def position(self) -> np.ndarray:
        """Current position estimate (x, y) in metres."""
        return np.array([self._x, self._y])

    @property
    def velocity(self) -> np.ndarray:
        """Last velocity estimate (vx, vy) in m/s; (0, 0) before the first one."""
        return np.array([self._vx, self._vy])

    @property
    def time(self) -> Optional[float]:
        """Time stamp of the last position estimate (None before the first)."""
        return self._t_est

    @property
    def stats(self) -> ReckonerStats:
        return self._stats

    @property
    def batches_windows(self) -> bool:
        """True when ``push_many`` runs the windows it completes in batches (see ``max_batch``)."""
        return self._max_batch > 1

    def _is_batch_invariant(self) -> bool:
        """Does the model give the same bits for each window alone as inside batches of 2, 3, ... max_batch?

        Checked on ``max_batch`` random windows (an empirical check: kernels are chosen by shape, so random
        values exercise the same code paths as real ones).
        """
        rng = np.random.default_rng(0)
        n = self._max_batch
        X = rng.normal(size=(n, 6, self.window)).astype(np.float32)
        X[:, 3:] += np.float32(3.0)  # accel-like offsets, so the probe is not all near zero
        name, out = self.info.input_name, self._outs
        alone_rows = 2 if self.match_offline else 1
        one = np.zeros((alone_rows, 6, self.window), np.float32)
        alone = []
        for j in range(n):
            one[0] = X[j]
            alone.append(np.array(self.session.run(out, {name: one})[0][0]))
        alone = np.stack(alone)
        for k in sorted({min(2, n), min(3, n), max(n // 2, 1), n}):
            if k < alone_rows:
                continue
            if not np.array_equal(np.asarray(self.session.run(out, {name: X[:k]})[0])[:k], alone[:k]):
                return False
        return True

    # ---------------------------------------------------------------- core
    def _restart_segment(self, t_before: float, t_after: float) -> None:
        st = self._stats
        st.gaps += 1
        if len(st.gap_events) < MAX_GAP_EVENTS:
            st.gap_events.append((t_before, t_after))
        self._rs.reset()
        self._pos = 0
        self._countdown = self.window

    def _window_into(self, dst: np.ndarray) -> None:
        """Copy the ring, oldest sample first, into ``dst`` (6, window)."""
        W = self.window
        h = self._pos  # oldest sample in the ring
        ring = self._ring
        if h == 0:
            dst[:] = ring.T
        else:
            dst[:, :W - h] = ring[h:].T
            dst[:, W - h:] = ring[:h].T

    def _infer(self, t_stamp: float):
        self._window_into(self._inp[0])
        st = self._stats
        t0 = _time.perf_counter()
        v = self.session.run(self._outs, self._feed)[0]
        st.inference_seconds += _time.perf_counter() - t0
        st.inferences += 1
        st.inference_calls += 1
        return self._integrate(float(v[0, 0]), float(v[0, 1]), t_stamp)

    def _queue(self, t_stamp: float, rows: list) -> None:
        """Keep the current window for the next batched call (push_many only)."""
        self._window_into(self._batch[len(self._batch_stamps)])
        self._batch_stamps.append(t_stamp)
        if len(self._batch_stamps) == self._max_batch:
            self._flush(rows)

    def _flush(self, rows: list) -> None:
        """Run the queued windows in one call and integrate them in order."""
        stamps = self._batch_stamps
        k = len(stamps)
        if k == 0:
            return
        self._batch_stamps = []  # taken now: an ONNX Runtime error must not leave them to run again
        n = max(k, 2) if self.match_offline else k
        if n > k:
            self._batch[k:n] = 0.0
        st = self._stats
        t0 = _time.perf_counter()
        V = self.session.run(self._outs, {self.info.input_name: self._batch[:n]})[0]
        st.inference_seconds += _time.perf_counter() - t0
        st.inferences += k
        st.inference_calls += 1
        for j in range(k):
            row = self._integrate(float(V[j, 0]), float(V[j, 1]), stamps[j])
            if row is not None:
                rows.append(row)

    def _integrate(self, vx: float, vy: float, t_stamp: float):
        st = self._stats
        if not (math.isfinite(vx) and math.isfinite(vy)):
            st.nonfinite_velocity += 1
            return None
        self._vx, self._vy = vx, vy
        dt = self.step_seconds
        self._x = self._x + vx * dt
        self._y = self._y + vy * dt
        self._t_est = t_stamp
        st.estimates += 1
        return (t_stamp, self._x, self._y)

    def push(self, t, gyro, accel, game_rv) -> np.ndarray:
        """Feed one sample: ``t`` seconds, ``gyro`` (3,) rad/s, ``accel`` (3,)
        m/s^2 (device frame), ``game_rv`` (4,) quaternion (w, x, y, z).

        Returns the position estimates produced, ``(k, 3)`` rows ``(t, x, y)``.
        """
        try:
            if type(gyro) is np.ndarray:
                gyro = gyro.tolist() if gyro.shape == (3,) else ()
            if type(accel) is np.ndarray:
                accel = accel.tolist() if accel.shape == (3,) else ()
            if type(game_rv) is np.ndarray:
                game_rv = game_rv.tolist() if game_rv.shape == (4,) else ()
            if type(t) is np.ndarray and t.ndim:
                raise ValueError
            gx, gy, gz = gyro
            ax, ay, az = accel
            qw, qx, qy, qz = game_rv
            t = float(t)
            gx = float(gx)
            gy = float(gy)
            gz = float(gz)
            ax = float(ax)
            ay = float(ay)
            az = float(az)
            qw = float(qw)
            qx = float(qx)
            qy = float(qy)
            qz = float(qz)
        except (TypeError, ValueError):
            raise ValueError("push() expects a scalar t, gyro (3,), accel (3,) and game_rv (4,) (w, x, y, z); "
                             "use push_many() for arrays") from None
        st = self._stats
        st.samples_in += 1
        s = t + gx + gy + gz + ax + ay + az + qw + qx + qy + qz
        if not math.isfinite(s):
            isf = math.isfinite
            if not (isf(t) and isf(gx) and isf(gy) and isf(gz) and isf(ax) and isf(ay) and isf(az)
                    and isf(qw) and isf(qx) and isf(qy) and isf(qz)):
                st.dropped_nonfinite += 1
                return _EMPTY
        if gx * gx + gy * gy + gz * gz + ax * ax + ay * ay + az * az > _MAX_SS:
            st.dropped_out_of_range += 1
            return _EMPTY
        dn = abs(math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) - 1.0)
        if not dn <= self.quat_norm_tol:
            st.dropped_bad_quat += 1
            return _EMPTY
        t_last = self._t_last
        if not t > t_last:
            if t == t_last:
                st.dropped_time_repeat += 1
            else:
                st.dropped_time_backwards += 1
            return _EMPTY
        st.samples_accepted += 1
        if dn > RENORM_REPORT_EPS:
            st.quat_renormalized += 1
        if t - t_last > self.max_gap_s and t_last != -math.inf:
            self._restart_segment(t_last, t)
        self._t_last = t
        if not self._rs.started:
            st.segments += 1
        pts = self._rs.push(t, gx, gy, gz, ax, ay, az, qw, qx, qy, qz)
        if not pts:
            return _EMPTY
        st.resampled += len(pts)
        rotor = self.rotor
        mv = self._ring_mv
        W = self.window
        rows = None
        for tg, gx, gy, gz, ax, ay, az, ow, ox, oy, oz in pts:
            if rotor is not None:
                rw, rx, ry, rz = rotor
                ow, ox, oy, oz = (rw * ow - rx * ox - ry * oy - rz * oz,
                                  rw * ox + rx * ow + ry * oz - rz * oy,
                                  rw * oy - rx * oz + ry * ow + rz * ox,
                                  rw * oz + rx * oy - ry * ox + rz * ow)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rotation_terms(ow, ox, oy, oz)
            p = self._pos
            o = 6 * p
            mv[o] = r00 * gx + r01 * gy + r02 * gz
            mv[o + 1] = r10 * gx + r11 * gy + r12 * gz
            mv[o + 2] = r20 * gx + r21 * gy + r22 * gz
            mv[o + 3] = r00 * ax + r01 * ay + r02 * az
            mv[o + 4] = r10 * ax + r11 * ay + r12 * az
            mv[o + 5] = r20 * ax + r21 * ay + r22 * az
            p += 1
            self._pos = 0 if p == W else p
            self._countdown -= 1
            if self._countdown == 0:
                self._countdown = self.step
                row = self._infer(tg)
                if row is not None:
                    if rows is None:
                        rows = [row]
                    else:
                        rows.append(row)
        if rows is None:
            return _EMPTY
        return np.array(rows)

    def _consume(self, tg: np.ndarray, F: np.ndarray, rows: list) -> None:
        """Write grid samples ``F`` (n,6) float32 into the ring, inferring when due."""
        n = F.shape[0]
        W = self.window
        ring = self._ring
        self._stats.resampled += n
        i = 0
        while i < n:
            take = min(self._countdown, n - i)
            p = self._pos
            first = min(take, W - p)
            ring[p:p + first] = F[i:i + first]
            if take > first:
                ring[:take - first] = F[i + first:i + take]
            p += take
            self._pos = p - W if p >= W else p
            self._countdown -= take
            i += take
            if self._countdown == 0:
                self._countdown = self.step
                if self._max_batch > 1:
                    self._queue(float(tg[i - 1]), rows)
                else:
                    row = self._infer(float(tg[i - 1]))
                    if row is not None:
                        rows.append(row)

    def _process_segment(self, t, gyro, accel, q, rows) -> None:
        if not self._rs.started:
            self._stats.segments += 1
        for a in range(0, t.shape[0], _CHUNK):
            b = a + _CHUNK
            tg, g, ac, qg = self._rs.push_many(t[a:b], gyro[a:b], accel[a:b], q[a:b])
            if tg.shape[0]:
                F = to_model_frame(self.rotor, g, ac, qg).astype(np.float32)
                self._consume(tg, F, rows)

    def push_many(self, t, gyro, accel, game_rv) -> np.ndarray:
        """Feed arrays ``t (m,)``, ``gyro (m,3)``, ``accel (m,3)``, ``game_rv (m,4)``.

        Same result as calling :meth:`push` on each row (any chunking).
        """
        t, gyro, accel, q = _check_arrays(t, gyro, accel, game_rv)
        if t.shape[0] == 0:
            return _EMPTY
        idx, gap, prev = _validate(t, gyro, accel, q, self._t_last, self.quat_norm_tol, self.max_gap_s,
                                   self._stats)
        if idx.shape[0] == 0:
            return _EMPTY
        rows: list = []
        n = idx.shape[0]
        a = 0
        for c in np.flatnonzero(gap).tolist() + [n]:
            if c > a:
                sel = idx[a:c]
                self._process_segment(t[sel], gyro[sel], accel[sel], q[sel], rows)
            if c < n:
                self._restart_segment(float(prev[c]), float(t[idx[c]]))
            a = c
        self._flush(rows)
        self._t_last = float(t[idx[-1]])
        if not rows:
            return _EMPTY
        return np.array(rows)


def reckon_offline(model_path, t, gyro, accel, game_rv, *, step: Optional[int] = None,
                   window: Optional[int] = None, sample_rate_hz: Optional[float] = None, rotor=None,
                   max_gap_s: float = 0.5, quat_norm_tol: float = 0.1, origin=(0.0, 0.0), providers=None,
                   threads: int = 1, max_batch: Optional[int] = None, return_stats: bool = False):
    """Dead-reckon whole arrays: same validation and resampling as
    :class:`DeadReckoner`, all windows in one batch, then integration.

    Returns ``(t_est (M+1,), pos (M+1, 2))``: row 0 is ``origin`` stamped one
    step before the first estimate, rows 1.. equal the rows streaming returns
    (bit-identical with ``DeadReckoner(match_offline=True)``, or with the
    default when the model's kernels are batch-invariant).  Batches are at
    least 2 windows (a single window is zero-padded) on dynamic-batch models.
    No estimate -> empty arrays.  ``return_stats=True`` also returns
    :class:`ReckonerStats`.
    """
    session = load_session(model_path, providers=providers, threads=threads)
    info = read_model_info(session, window=window, step=step, sample_rate_hz=sample_rate_hz)
    W, S, rate = info.window, info.step, info.sample_rate_hz
    stats = ReckonerStats()
    X, ts = segment_windows(grid_segments(t, gyro, accel, game_rv, rate, rotor=rotor, max_gap_s=max_gap_s,
                                           quat_norm_tol=quat_norm_tol, stats=stats), W, S)
    if X.shape[0]:
        V = run_windows(session, X, info, max_batch=max_batch, min_batch=2)
    else:
        ts = np.zeros(0)
        V = np.zeros((0, 2), np.float32)
    stats.inferences = int(V.shape[0])
    ok = np.isfinite(V).all(axis=1)
    stats.nonfinite_velocity = int(V.shape[0] - np.count_nonzero(ok))
    V = V[ok]
    ts = ts[ok]
    stats.estimates = int(V.shape[0])
    dt = S / rate
    if V.shape[0] == 0:
        t_est, pos = np.zeros(0), np.zeros((0, 2))
    else:
        inc = np.empty((V.shape[0] + 1, 2))
        inc[0] = [float(origin[0]), float(origin[1])]
        inc[1:] = V.astype(np.float64) * dt
        pos = np.add.accumulate(inc, axis=0)
        t_est = np.concatenate([[ts[0] - dt], ts])
    if return_stats:
        return t_est, pos, stats
    return t_est, pos


def grid_segments(t, gyro, accel, game_rv, rate_hz: float, *, rotor=None, max_gap_s: float = 0.5,
                  quat_norm_tol: float = 0.1, stats: Optional[ReckonerStats] = None):
    """The model's input as the reckoner builds it, one uniform-grid segment at a time.

    Validates like :class:`DeadReckoner` (bad samples dropped, counted in ``stats`` when given), splits at
    gaps longer than ``max_gap_s``, resamples each segment with :class:`StreamResampler` and rotates it
    with :func:`to_model_frame` (``rotor`` a quaternion or None for identity). Yields ``(t_grid (n,),
    features (n, 6) float64)`` per segment; the reckoner's float32 ring holds exactly ``features`` cast to
    float32.
    """
    rot = _normalize_rotor(rotor)
    t, gyro, accel, q = _check_arrays(t, gyro, accel, game_rv)
    stats = stats if stats is not None else ReckonerStats()
    idx, gap, prev = _validate(t, gyro, accel, q, -math.inf, float(quat_norm_tol), float(max_gap_s), stats)
    n_acc = idx.shape[0]
    a = 0
    for c in np.flatnonzero(gap).tolist() + [n_acc]:
        s, e = a, c
        a = c
        if c < n_acc:
            stats.gaps += 1
            if len(stats.gap_events) < MAX_GAP_EVENTS:
                stats.gap_events.append((float(prev[c]), float(t[idx[c]])))
        if e <= s:
            continue
        stats.segments += 1
        sel = idx[s:e]
        tg, g, ac, qg = StreamResampler(rate_hz).push_many(t[sel], gyro[sel], accel[sel], q[sel])
        stats.resampled += tg.shape[0]
        yield tg, to_model_frame(rot, g, ac, qg)


def model_features(rec, rate_hz: float = 200.0, *, max_gap_s: float = 0.5,
                   quat_norm_tol: float = 0.1) -> Tuple[np.ndarray, np.ndarray]:
    """A :class:`~tinyio_runtime.io.Recording` as the model sees it: ``(t_grid (N,), features (N, 6))``.

    float64 features ``[gyro xyz, accel xyz]`` in the model frame (``rec.rotor * game_rv``, identity when
    ``rec.rotor`` is None) on the uniform ``rate_hz`` grid, exactly what :class:`DeadReckoner` streams
    (see :func:`grid_segments`). Segments separated by gaps are concatenated (``t_grid`` jumps there);
    :func:`model_windows` gives windows that never straddle a gap.
    """
    parts = list(grid_segments(rec.t, rec.gyro, rec.accel, rec.game_rv, rate_hz, rotor=rec.rotor,
                               max_gap_s=max_gap_s, quat_norm_tol=quat_norm_tol))
    if not parts:
        return np.zeros(0), np.zeros((0, 6))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def model_windows(rec, window: int = 200, step: int = 10, rate_hz: float = 200.0, *, max_gap_s: float = 0.5,
                  quat_norm_tol: float = 0.1) -> Tuple[np.ndarray, np.ndarray]:
    """The windows :class:`DeadReckoner` runs the model on for ``rec``: ``(X (M, 6, window) float32,
    t_end (M,))``, ``t_end`` the time of each window's last grid sample (where the reckoner stamps the
    position it integrates). Windows start a new count after every gap, as in the reckoner.
    """
    return segment_windows(grid_segments(rec.t, rec.gyro, rec.accel, rec.game_rv, rate_hz, rotor=rec.rotor,
                                          max_gap_s=max_gap_s, quat_norm_tol=quat_norm_tol), window, step)


def segment_windows(segments, window: int, step: int) -> Tuple[np.ndarray, np.ndarray]:
    """Float32 windows ``(M, 6, window)`` every ``step`` grid samples of each segment, and their end times."""
    windows, stamps = [], []
    for tg, F in segments:
        n = tg.shape[0]
        if n < window:
            continue
        ends = np.arange(window - 1, n, step)
        view = np.lib.stride_tricks.sliding_window_view(F.astype(np.float32), window, axis=0)  # (n-W+1, 6, W)
        windows.append(view[ends - (window - 1)])
        stamps.append(tg[ends])
    if not windows:
        return np.zeros((0, 6, window), np.float32), np.zeros(0)
    return np.concatenate(windows), np.concatenate(stamps)
