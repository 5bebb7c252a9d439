"""Phone sensor conventions, recognised from the samples themselves: accelerometer units and sign, and which
way an orientation quaternion turns.

The model is trained in Android's conventions: acceleration in m/s^2 with gravity included and **+g up at
rest** (the accelerometer measures the force that holds the phone up: flat on a table, ``z = +9.81``), the
gyroscope in rad/s (right-handed, the same on every platform), the orientation a unit quaternion
**device -> world** with world ``+z`` up. iOS's CoreMotion gives acceleration in **g** with the **opposite
sign** (flat on a table, ``z = -1``), so ``a = -9.80665 * a_g``, and time stamps in seconds since boot (any
origin is fine for the reckoner: only steps matter).

Recognised from the data, not from a flag:

* **units**: the median ``|a|`` of a gravity-included accelerometer is about 1 in g and about 9.8 in m/s^2
  (:func:`accel_unit`);
* **sign**: with an orientation, the accelerometer rotated into the world frame has ``z`` about ``+g`` in
  Android's convention and ``-g`` in iOS's (:func:`world_vertical`); without one, the platform an export
  names decides, and failing that g units mean CoreMotion (Android never reports g);
* **quaternion direction** (device -> world or world -> device): the body rate implied by consecutive
  quaternions matches the gyroscope only for the right one (:func:`quaternion_direction`).

Only numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .frames import quat_conj, quat_mul, quat_rotate

G = 9.80665  # standard gravity, m/s^2 (CoreMotion's g and Sensor Logger's)
G_UNIT_RANGE = (0.5, 1.6)  # median |a| in this range: the accelerometer is in g
MPS2_RANGE = (4.0, 16.0)  # ... in this range: m/s^2 with gravity
SIGN_EVIDENCE = 0.5  # |mean world z| / median |a| above this: the orientation tells the sign
GRAVITY_SHARE = 0.3  # |mean a| / median |a| above this: the samples hold gravity (random or linear ones do not)
DIRECTION_MARGIN = 0.2  # gyro agreement of one quaternion direction over the other needed to choose it
CHECK_SAMPLES = 20000  # samples looked at (evenly spread) to tell a convention: enough, and bounded work


def _spread(n: int, k: int = CHECK_SAMPLES) -> np.ndarray:
    """At most ``k`` indices spread evenly over ``range(n)``."""
    return np.unique(np.linspace(0, n - 1, min(n, k)).astype(np.int64)) if n else np.zeros(0, np.int64)


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(arrays[0].shape[0], bool)
    for a in arrays:
        ok &= np.isfinite(a).all(axis=1)
    return ok


def median_norm(accel) -> float:
    """Median ``|a|`` of the finite rows of ``accel`` (N, 3), over at most :data:`CHECK_SAMPLES` of them."""
    a = np.asarray(accel, np.float64)
    a = a[_spread(a.shape[0])]
    a = a[_finite_rows(a)]
    return float(np.median(np.linalg.norm(a, axis=1))) if a.shape[0] else float("nan")


def gravity_share(accel) -> float:
    """``|mean a| / median |a|`` of the finite rows: near 1 for a gravity-included accelerometer on a phone
    that does not turn over, near 0 for samples without gravity (NaN without finite samples)."""
    a = np.asarray(accel, np.float64)
    a = a[_spread(a.shape[0])]
    a = a[_finite_rows(a)]
    if not a.shape[0]:
        return float("nan")
    norm = float(np.median(np.linalg.norm(a, axis=1)))
    return float(np.linalg.norm(a.mean(axis=0)) / norm) if norm > 0 else float("nan")


def accel_unit(accel) -> Optional[str]:
    """``"g"`` or ``"m/s^2"`` from the median magnitude of a gravity-included accelerometer; None when it is
    neither (another unit, or no finite samples). Call it only on samples known to hold gravity."""
    m = median_norm(accel)
    if G_UNIT_RANGE[0] <= m <= G_UNIT_RANGE[1]:
        return "g"
    if MPS2_RANGE[0] <= m <= MPS2_RANGE[1]:
        return "m/s^2"
    return None


def world_vertical(accel, q) -> float:
    """Median world ``z`` of ``accel`` rotated by ``q`` (device -> world), over the median ``|a|``: about +1
    in Android's convention, -1 in iOS's, near 0 when the quaternion's world is not gravity-aligned (NaN
    without finite samples). Medians, not means: one absurd sample (a glitch of 3e6 m/s^2) must not flip
    the sign of a whole recording."""
    a, q = np.asarray(accel, np.float64), np.asarray(q, np.float64)
    idx = _spread(a.shape[0])
    a, q = a[idx], q[idx]
    ok = _finite_rows(a, q) & (np.linalg.norm(q, axis=1) > 0.5)
    if not ok.any():
        return float("nan")
    a, q = a[ok], q[ok] / np.linalg.norm(q[ok], axis=1, keepdims=True)
    norm = float(np.median(np.linalg.norm(a, axis=1)))
    return float(np.median(quat_rotate(q, a)[:, 2]) / norm) if norm > 0 else float("nan")


@dataclass
class AccelConvention:
    """How to bring an accelerometer into Android's convention: multiply by ``factor``.

    ``unit`` ("g", "m/s^2" or None: not told), ``sign`` ("android" or "ios"), ``evidence`` (what told the
    sign), ``vertical`` (:func:`world_vertical`, NaN without an orientation) and ``note`` (what was
    converted, None when nothing was).
    """

    factor: float
    unit: Optional[str]
    sign: str
    evidence: str
    vertical: float = float("nan")

    @property
    def note(self) -> Optional[str]:
        """What was converted, for ``meta["accel_converted"]``; None when nothing was."""
        if self.factor == 1.0:
            return None
        if self.unit == "g":
            text = "accel converted from g, iOS sign" if self.sign == "ios" else "accel converted from g (Android sign)"
        else:
            text = "accel sign flipped (iOS sign)"
        return f"{text}: a = {self.factor:+.6g} x the file's ({self.evidence})"

    def as_meta(self) -> dict:
        """The facts for :attr:`Recording.meta` (``accel_convention``)."""
        out = {"unit": self.unit or "not told (magnitude neither ~1 g nor ~9.8 m/s^2)", "sign": self.sign,
               "sign_from": self.evidence, "factor": self.factor}
        if np.isfinite(self.vertical):
            out["world_vertical"] = round(self.vertical, 3)
        return out


def accel_convention(accel, q=None, platform: Optional[str] = None) -> AccelConvention:
    """The conversion that brings ``accel`` (N, 3, gravity included) into Android's convention.

    Units from the magnitude (:func:`accel_unit`), when the samples hold gravity (the orientation or
    :func:`gravity_share` says so; random or gravity-free samples are left as they are). Sign, in this order:
    the orientation ``q`` (device -> world, z up) when it tells (:data:`SIGN_EVIDENCE`); the ``platform`` an
    export names ("ios" or "android"); g units mean CoreMotion's (iOS) sign; else Android's.
    """
    vertical = world_vertical(accel, q) if q is not None else float("nan")
    has_gravity = (np.isfinite(vertical) and abs(vertical) >= SIGN_EVIDENCE) or gravity_share(accel) >= GRAVITY_SHARE
    unit = accel_unit(accel) if has_gravity else None
    scale = G if unit == "g" else 1.0
    if np.isfinite(vertical) and abs(vertical) >= SIGN_EVIDENCE:
        sign = "android" if vertical > 0 else "ios"
        evidence = f"the rotated accelerometer's world z is {vertical:+.2f} x |a|"
    elif platform in ("ios", "android"):
        sign = platform
        evidence = f"the export says {'iOS' if platform == 'ios' else 'Android'}"
    elif unit == "g":
        sign, evidence = "ios", "g units are CoreMotion's; no orientation tells the sign"
    else:
        sign, evidence = "android", "Android's convention assumed; nothing tells otherwise"
    return AccelConvention(scale * (-1.0 if sign == "ios" else 1.0), unit, sign, evidence, vertical)


def quaternion_direction(t, q, gyro) -> Optional[bool]:
    """True when ``q`` (N, 4) turns device -> world, False when world -> device, None when the gyroscope
    cannot tell (too little rotation or too few samples). ``t``, ``q``, ``gyro`` on one timeline.

    Device -> world quaternions advance as ``q[k+1] = q[k] * exp(w dt / 2)`` with ``w`` the gyroscope's body
    rate; world -> device ones as ``q[k+1] = exp(-w dt / 2) * q[k]``. Each hypothesis gives a body rate from
    consecutive quaternions; the one that agrees with the gyroscope is chosen.
    """
    t, q, gyro = (np.asarray(a, np.float64) for a in (t, q, gyro))
    idx = _spread(max(t.shape[0] - 1, 0))
    if idx.size < 10:
        return None
    dt = t[idx + 1] - t[idx]
    ok = (dt > 0) & (dt < 0.2) & _finite_rows(q[idx], q[idx + 1], gyro[idx])
    if np.count_nonzero(ok) < 10:
        return None
    i, dt, w = idx[ok], dt[ok][:, None], gyro[idx[ok]]
    q0, q1 = q[i], q[i + 1]
    body = quat_mul(quat_conj(q0), q1)  # device -> world hypothesis: exp(w dt / 2)
    world = quat_mul(q1, quat_conj(q0))  # world -> device hypothesis: exp(-w dt / 2)
    w_dev = 2.0 * np.sign(body[:, :1]) * body[:, 1:] / dt
    w_wld = -2.0 * np.sign(world[:, :1]) * world[:, 1:] / dt
    energy = float(np.sum(w * w))
    if not energy > 0:
        return None
    agree_dev = float(np.sum(w_dev * w)) / energy
    agree_wld = float(np.sum(w_wld * w)) / energy
    if max(agree_dev, agree_wld) < 0.5 or abs(agree_dev - agree_wld) < DIRECTION_MARGIN:
        return None
    return agree_dev > agree_wld
