"""Orientation for recordings whose phone gives none: a 6-axis (gyroscope + accelerometer) filter.

The model wants the device orientation as Android's *game rotation vector* gives it: device -> world, world
``+z`` up (gravity from the accelerometer), yaw arbitrary but steady (no magnetometer). Many recordings carry
no orientation at all (raw iPhone CoreMotion exports, research sets, phones without a rotation vector);
:func:`six_axis_orientation` computes one from the gyroscope and the accelerometer, and
:func:`resolve_orientation` decides, per :data:`ORIENTATION_MODES`, which orientation a recording uses.

The filter is Mahony's nonlinear complementary filter (Mahony, Hamel, Pflimlin 2008, "explicit
complementary filter") with three additions phones need:

* **initialisation** from the mean of the first :data:`INIT_SECONDS` of accelerometer samples, each turned
  by the gyro into the first sample's frame (tilt; yaw 0), then a high gain for :data:`WARMUP_SECONDS`;
* **an accelerometer gate**: the correction is weighted by how close ``|a|`` is to g (full weight within
  :data:`GATE_FULL`, none beyond :data:`GATE_ZERO`), because walking and running shake the phone and the
  accelerometer then measures more than gravity; a small proportional gain (:data:`KP`, a ~2 s time
  constant) averages the remaining step accelerations out;
* **gyro bias**: Mahony's integral term (tilt axes, while moving) plus a still-phone estimate (all three
  axes, including the one about gravity the accelerometer cannot see): where the phone has been still for
  :data:`STILL_SECONDS` (gyro and ``|a|`` steady), the bias is the mean gyro reading (forgetting over
  :data:`BIAS_TIME_CONSTANT`).

The gyro is integrated at every sample (vectorised); the correction is applied once every
:data:`BLOCK_SECONDS`, from that block's samples rotated into its first sample's frame, so the one Python
loop runs 25 times a second of recording, not 200.
Only the standard library and numpy.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from .frames import (
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
    quat_yaw,
    yaw_quat,
)
from .recording import Recording, RecordingError

ORIENTATION_MODES = ("auto", "phone", "6axis")
SIX_AXIS_SOURCE = "6-axis filter (gyro + accelerometer)"

GRAVITY = 9.80665
KP = 0.5  # rad/s per unit of (unit-vector) tilt error: crossover ~0.08 Hz, well below a 2 Hz gait
KI = 0.01  # integral gain of the bias estimate (tilt axes)
KP_WARMUP = 5.0  # gain while the filter settles after the start or a gap
WARMUP_SECONDS = 2.0
INIT_SECONDS = 1.0  # accelerometer samples averaged (in one frame, by the gyro) for the initial tilt
GATE_FULL = 0.1 * GRAVITY  # | |a| - g | below this: full accelerometer weight
GATE_ZERO = 0.4 * GRAVITY  # ... above this: no correction at all (a jolt, not gravity)
BIAS_GATE_FULL = 0.1 * GRAVITY  # the integral term's own, stricter gate
BIAS_GATE_ZERO = 0.3 * GRAVITY
STILL_SECONDS = 0.5  # a phone this long without motion: the gyro reads its bias
STILL_GYRO_STD = 0.01  # rad/s, per axis, over that window
STILL_ACCEL_STD = 0.1  # m/s^2, of |a|, over that window
STILL_MAX_RATE = 0.1  # rad/s: a faster steady turn is motion, never bias
BIAS_TIME_CONSTANT = 5.0  # s, of the still-phone bias estimate (the mean of all still samples until then)
MAX_BIAS = 0.2  # rad/s: the integral estimate is clamped to what a phone gyro's bias can be (raw iPhone 5: 0.1)
BLOCK_SECONDS = 0.04  # the correction is applied once a block of samples this long (the gyro every sample)
MAX_DT = 0.5  # s: a longer step is a gap; the gyro is not integrated across it and the filter re-settles


def _rolling_std(x: np.ndarray, n: int) -> np.ndarray:
    """Trailing-window standard deviation of ``x`` (N,) or (N, k) over ``n`` samples (NaN before ``n``)."""
    x = np.asarray(x, np.float64)
    out = np.full(x.shape, np.nan)
    if x.shape[0] < n or n < 2:
        return out
    c1 = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), x]), axis=0)
    c2 = np.cumsum(np.concatenate([np.zeros((1,) + x.shape[1:]), x * x]), axis=0)
    s1 = c1[n:] - c1[:-n]
    s2 = c2[n:] - c2[:-n]
    var = np.maximum(s2 / n - (s1 / n) ** 2, 0.0)
    out[n - 1:] = np.sqrt(var)
    return out


def still_mask(t, gyro, accel) -> np.ndarray:
    """(N,) bool: the phone has been still for the last :data:`STILL_SECONDS` (gyro per axis and ``|a|``
    steady, turning slower than :data:`STILL_MAX_RATE`): there its gyro reads its bias."""
    t = np.asarray(t, np.float64)
    gyro = np.asarray(gyro, np.float64)
    accel = np.asarray(accel, np.float64)
    if t.shape[0] < 3:
        return np.zeros(t.shape[0], bool)
    dt = np.diff(t)
    step = float(np.median(dt[np.isfinite(dt) & (dt > 0)])) if np.any(np.isfinite(dt) & (dt > 0)) else 0.0
    if not step > 0:
        return np.zeros(t.shape[0], bool)
    n = max(int(round(STILL_SECONDS / step)), 3)
    g_std = _rolling_std(gyro, n).max(axis=1)
    a_std = _rolling_std(np.linalg.norm(accel, axis=1), n)
    with np.errstate(invalid="ignore"):
        return (g_std < STILL_GYRO_STD) & (a_std < STILL_ACCEL_STD) & (np.linalg.norm(gyro, axis=1) < STILL_MAX_RATE)


def accel_weight(accel, full: Optional[float] = None, zero: Optional[float] = None) -> np.ndarray:
    """(N,) weight in [0, 1] of each accelerometer sample as a gravity measurement: 1 within ``full`` m/s^2
    of g (default :data:`GATE_FULL`), falling linearly to 0 at ``zero`` (:data:`GATE_ZERO`); non-finite: 0."""
    full = GATE_FULL if full is None else full
    zero = GATE_ZERO if zero is None else zero
    norm = np.linalg.norm(np.asarray(accel, np.float64), axis=1)
    dev = np.abs(norm - GRAVITY)
    w = np.clip((zero - dev) / (zero - full), 0.0, 1.0)
    return np.where(np.isfinite(w), w, 0.0)


def tilt_quat(up) -> np.ndarray:
    """The smallest rotation (w, x, y, z) taking the device-frame unit vector ``up`` (3,) onto world +z:
    a device -> world orientation with that tilt and (about) zero yaw."""
    ux, uy, uz = (float(v) for v in np.asarray(up, np.float64) / np.linalg.norm(up))
    # q = (1 + u.z, u x z) normalised; u x z = (uy, -ux, 0)
    w = 1.0 + uz
    if w < 1e-9:  # upside down: half a turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([w, uy, -ux, 0.0])
    return q / np.linalg.norm(q)


def _initial_up(t: np.ndarray, rates: np.ndarray, dts: np.ndarray, accel: np.ndarray,
                ok: np.ndarray) -> Optional[np.ndarray]:
    """Gravity's direction in the first sample's frame: the mean of the first :data:`INIT_SECONDS` of usable
    accelerometer samples, each turned by the integrated gyro into that frame (a world-frame mean: over a
    walk or a run the body's own acceleration averages out; a device-frame mean would not, as the phone
    turns). None when no sample is usable."""
    idx = np.flatnonzero(ok)
    if idx.size == 0 or not np.isfinite(t[idx[0]]):
        return None
    last = int(np.searchsorted(t[idx], t[idx[0]] + INIT_SECONDS, side="right"))
    end = int(idx[max(last, 1) - 1]) + 1
    steps = quat_from_rotvec(rates[:end] * dts[:end, None])
    frames = np.empty_like(steps)
    frames[0] = (1.0, 0.0, 0.0, 0.0)
    for i in range(1, end):
        frames[i] = quat_mul(frames[i - 1], steps[i])
    use = ok[:end]
    mean = quat_rotate(frames[use], accel[:end][use]).mean(axis=0)
    norm = float(np.linalg.norm(mean))
    return mean / norm if norm > 0 else None


def _block_length(t: np.ndarray) -> int:
    """Samples per block: about :data:`BLOCK_SECONDS` at the recording's median rate (at least 1)."""
    d = np.diff(t)
    d = d[np.isfinite(d) & (d > 0)]
    if d.size == 0:
        return 1
    return max(int(round(BLOCK_SECONDS / float(np.median(d)))), 1)


def six_axis_orientation(t, gyro, accel, *, kp: float = KP, ki: float = KI,
                         block: Optional[int] = None) -> np.ndarray:
    """Device -> world unit quaternions (N, 4) (w, x, y, z; world +z up, yaw arbitrary: about 0 at the start)
    from gyroscope (N, 3) rad/s and accelerometer (N, 3) m/s^2 (gravity included, +g up at rest) at times
    ``t`` (N,) seconds, with the filter of the module docstring.

    The gyro is integrated sample by sample (``q[i] = q[i-1] exp(w[i] dt[i] / 2)``, vectorised within
    blocks of ``block`` samples, default about :data:`BLOCK_SECONDS`); the accelerometer correction and the
    bias are applied once a block, from the block's samples rotated into its first sample's frame, so the
    Python loop runs once a block, not once a sample (``block=1``: the textbook per-sample filter).
    Samples with a non-finite value keep the previous orientation (the reckoner drops them anyway); a step
    longer than :data:`MAX_DT`, or backwards, integrates nothing. Raises ``ValueError`` for mismatched
    shapes; returns the identity everywhere when no accelerometer sample is usable.
    """
    t = np.asarray(t, np.float64).reshape(-1)
    gyro = np.asarray(gyro, np.float64)
    accel = np.asarray(accel, np.float64)
    n = t.shape[0]
    if gyro.shape != (n, 3) or accel.shape != (n, 3):
        raise ValueError(f"t (N,), gyro and accel (N, 3) expected, got {t.shape}, {gyro.shape}, {accel.shape}")
    out = np.zeros((n, 4))
    out[:, 0] = 1.0
    ok = np.isfinite(gyro).all(axis=1) & np.isfinite(accel).all(axis=1) & np.isfinite(t)
    anorm = np.linalg.norm(accel, axis=1)
    ok_acc = ok & (anorm > 0)
    k = int(block) if block else _block_length(t)
    if k < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    nb = -(-n // k)
    pad = nb * k - n

    dts = np.zeros(n)
    restart = np.zeros(n, bool)
    if n > 1:
        d = np.diff(t)
        good = np.isfinite(d) & (d > 0) & (d <= MAX_DT)
        dts[1:] = np.where(good, d, 0.0)
        restart[1:] = ~(np.isfinite(d) & (d <= MAX_DT))
    dts[~ok] = 0.0
    still = still_mask(t, gyro, accel) & ok
    weight = np.where(ok_acc, accel_weight(accel), 0.0) * dts
    bias_weight = np.where(ok_acc, accel_weight(accel, BIAS_GATE_FULL, BIAS_GATE_ZERO), 0.0) * dts
    with np.errstate(invalid="ignore", divide="ignore"):
        a_unit = np.where(ok_acc[:, None], accel / np.where(anorm > 0, anorm, 1.0)[:, None], 0.0)
    rates = np.where(ok[:, None], gyro, 0.0)
    up = _initial_up(t, rates, dts, accel, ok_acc) if n else None
    if up is None:
        return out

    def blocks(x: np.ndarray, fill: float = 0.0) -> np.ndarray:
        x = np.concatenate([x, np.full((pad,) + x.shape[1:], fill)]) if pad else x
        return x.reshape((nb, k) + x.shape[1:])

    # within each block, the gyro-only rotation from the block's start to every sample: P[b, j]
    steps = blocks(quat_from_rotvec(rates * dts[:, None]))
    if pad:
        steps[-1, k - pad:] = [1.0, 0.0, 0.0, 0.0]
    rel = np.empty_like(steps)
    rel[:, 0] = steps[:, 0]
    for j in range(1, k):
        rel[:, j] = quat_mul(rel[:, j - 1], steps[:, j])
    rel /= np.linalg.norm(rel, axis=-1, keepdims=True)
    # per block, in its start frame: the weighted accelerometer directions (sum w dt a'), the bias's lever
    # (sum dt R(P)), the still samples' gyro sum and count, whether the block starts the walk or follows a gap
    a_start = quat_rotate(rel, blocks(a_unit))
    acc_sum = np.einsum("bj,bjc->bc", blocks(weight), a_start)
    bias_acc_sum = np.einsum("bj,bjc->bc", blocks(bias_weight), a_start)
    del a_start
    bias_lever = np.einsum("bj,bjrc->brc", blocks(dts), quat_to_matrix(rel))
    still_b = blocks(still.astype(np.float64))
    still_sum = np.einsum("bj,bjc->bc", still_b, blocks(rates))
    still_count = still_b.sum(axis=1)
    first_t = blocks(np.where(np.isfinite(t), t, np.nan), np.nan)[:, 0]
    restarts = blocks(restart.astype(np.float64)).any(axis=1)
    rel_end = rel[:, -1]

    qw, qx, qy, qz = (float(v) for v in tilt_quat(up))
    bx = by = bz = 0.0
    still_seen = 0.0
    step = float(np.median(dts[dts > 0])) if np.any(dts > 0) else 0.0
    forget = step / BIAS_TIME_CONSTANT
    t_settle = float(t[np.flatnonzero(ok)[0]]) + WARMUP_SECONDS
    starts = np.empty((nb, 4))
    # plain Python floats in the loop: numpy scalars are ~20x slower
    loop = zip(acc_sum.tolist(), bias_acc_sum.tolist(), bias_lever.tolist(), still_sum.tolist(),
               still_count.tolist(), first_t.tolist(), restarts.tolist(), rel_end.tolist())
    for b, (acc, bias_acc, lever, gsum, gcount, tb, restarted, pend) in enumerate(loop):
        if restarted and math.isfinite(tb):
            t_settle = tb + WARMUP_SECONDS
        warm = not (tb >= t_settle)  # NaN time (no usable sample): treated as warming up, and weightless
        if gcount > 0:  # still: the gyro reads its bias (a running mean, then forgetting)
            still_seen += gcount
            u = max(min(gcount * forget, 1.0), gcount / still_seen)
            bx += u * (gsum[0] / gcount - bx)
            by += u * (gsum[1] / gcount - by)
            bz += u * (gsum[2] / gcount - bz)
        # gravity direction ("up") the current estimate predicts in the block's start frame: R^T z
        vx = 2.0 * (qx * qz - qw * qy)
        vy = 2.0 * (qy * qz + qw * qx)
        vz = qw * qw - qx * qx - qy * qy + qz * qz
        ax, ay, az = acc
        ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
        gain = KP_WARMUP if warm else kp
        (l00, l01, l02), (l10, l11, l12), (l20, l21, l22) = lever
        # the block's correction as a rotation vector: accelerometer feedback minus the bias turned
        rx = gain * ex - (l00 * bx + l01 * by + l02 * bz)
        ry = gain * ey - (l10 * bx + l11 * by + l12 * bz)
        rz = gain * ez - (l20 * bx + l21 * by + l22 * bz)
        if gcount == 0 and not warm:
            # the integral term: the bias is what keeps the tilt error from closing
            ax, ay, az = bias_acc  # from the samples closest to g only: a bias is slow, a shake is not
            bx = min(max(bx - ki * (ay * vz - az * vy), -MAX_BIAS), MAX_BIAS)
            by = min(max(by - ki * (az * vx - ax * vz), -MAX_BIAS), MAX_BIAS)
            bz = min(max(bz - ki * (ax * vy - ay * vx), -MAX_BIAS), MAX_BIAS)
        half = 0.5 * math.sqrt(rx * rx + ry * ry + rz * rz)
        s = math.sin(half) / (2.0 * half) if half > 1e-12 else 0.5
        cw, cx, cy, cz = math.cos(half), s * rx, s * ry, s * rz
        qw, qx, qy, qz = (qw * cw - qx * cx - qy * cy - qz * cz,
                          qw * cx + qx * cw + qy * cz - qz * cy,
                          qw * cy - qx * cz + qy * cw + qz * cx,
                          qw * cz + qx * cy - qy * cx + qz * cw)
        starts[b] = (qw, qx, qy, qz)
        pw, px, py, pz = pend
        qw, qx, qy, qz = (qw * pw - qx * px - qy * py - qz * pz,
                          qw * px + qx * pw + qy * pz - qz * py,
                          qw * py - qx * pz + qy * pw + qz * px,
                          qw * pz + qx * py - qy * px + qz * pw)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
    q = quat_mul(starts[:, None, :], rel).reshape(-1, 4)[:n]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def tilt_error_deg(q_est, q_ref) -> np.ndarray:
    """(N,) angle in degrees between the gravity directions two orientation sequences (N, 4) (device ->
    world, z up) predict in the device frame: the tilt error, blind to their yaw frames."""
    up = np.array([0.0, 0.0, 1.0])
    a = quat_rotate(quat_conj(quat_normalize(q_est)), up)
    b = quat_rotate(quat_conj(quat_normalize(q_ref)), up)
    cos = np.clip(np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def relative_yaw_deg(q_est, q_ref) -> np.ndarray:
    """(N,) yaw in degrees of ``q_ref * conj(q_est)`` (the world-frame rotation between the two), unwrapped:
    constant when the two differ only by their arbitrary yaw frames; its change over time is yaw drift."""
    d = quat_mul(quat_normalize(q_ref), quat_conj(quat_normalize(q_est)))
    return np.degrees(np.unwrap(quat_yaw(d)))


def _carry_rotor(rotor: Optional[np.ndarray], q_old0: np.ndarray, q_new0: np.ndarray) -> Optional[np.ndarray]:
    """A rotor for the new orientation that puts its first heading (the device x axis's, projected on the
    horizontal) where the old rotor put the old one: a turn about +z only, as both frames are z-up."""
    if rotor is None:
        return None
    heading_old = quat_yaw(quat_mul(np.asarray(rotor, np.float64), q_old0))
    return yaw_quat(heading_old - quat_yaw(q_new0))


def resolve_orientation(rec: Recording, mode: str = "auto") -> Recording:
    """The recording with the orientation ``mode`` asks for (a new :class:`Recording`; ``rec`` unchanged).

    * ``"auto"``: the phone's own (``rec.game_rv``) when the recording has one, else the 6-axis filter;
    * ``"phone"``: the phone's own; :class:`RecordingError` when there is none;
    * ``"6axis"``: always the 6-axis filter (:func:`six_axis_orientation`), even over the phone's.

    ``meta["orientation"]`` names the source used (:data:`SIX_AXIS_SOURCE` for the filter) and
    ``meta["orientation_note"]`` says why. A RoNIN rotor is carried over onto the filter's yaw frame.
    """
    if mode not in ORIENTATION_MODES:
        raise ValueError(f"orientation mode must be one of {', '.join(ORIENTATION_MODES)}, got {mode!r}")
    meta = dict(rec.meta)
    has_phone = rec.game_rv is not None
    if mode == "phone" and not has_phone:
        raise RecordingError(f"{rec.path}: --orientation phone: the recording has no orientation sensor "
                             f"(use --orientation auto or 6axis for the gyro + accelerometer filter)")
    if has_phone and mode in ("auto", "phone"):
        if not meta.get("orientation"):
            meta["orientation"] = "the phone's orientation sensor"
        if mode == "phone":
            meta["orientation_note"] = "asked for (--orientation phone)"
        return dataclasses.replace(rec, meta=meta)
    q = six_axis_orientation(rec.t, rec.gyro, rec.accel)
    rotor = rec.rotor
    if has_phone:
        phone = meta.get("orientation") or "the phone's orientation sensor"
        meta["orientation_note"] = f"asked for (--orientation 6axis); the recording's {phone} was not used"
        meta["orientation_replaced"] = phone
        if rotor is not None and len(rec):
            rotor = _carry_rotor(rotor, np.asarray(rec.game_rv[0], np.float64), q[0])
    else:
        meta["orientation_note"] = "the recording has no orientation sensor"
    meta["orientation"] = SIX_AXIS_SOURCE
    return dataclasses.replace(rec, game_rv=q, rotor=rotor, meta=meta)
