"""Quaternions and coordinate frames (numpy only, vectorised).

Conventions
-----------
* Quaternions are arrays ``(..., 4)`` ordered ``(w, x, y, z)``.
* Products are Hamilton products.
* A quaternion ``q`` describes the orientation of the device: it rotates a
  device-frame vector into the world frame, ``v_w = q v_d q*``.
* The world frame is gravity aligned with ``+z`` up (RoNIN / Android
  game-rotation-vector convention); yaw is the rotation about ``+z``.

All functions broadcast over leading dimensions and return float64 arrays.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "quat_mul",
    "quat_conj",
    "quat_normalize",
    "quat_rotate",
    "yaw_quat",
    "quat_yaw",
    "quat_slerp",
    "quat_from_axis_angle",
    "quat_from_rotvec",
    "quat_to_rotvec",
    "quat_to_matrix",
    "ronin_init_rotor",
    "to_global_frame",
]


def _as_quat(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion array must have shape (..., 4), got {q.shape}")
    return q


def _as_vec3(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape[-1:] != (3,):
        raise ValueError(f"vector array must have shape (..., 3), got {v.shape}")
    return v


def quat_mul(p, q) -> np.ndarray:
    """Hamilton product ``p * q`` of ``(..., 4)`` arrays (broadcasting)."""
    p = _as_quat(p)
    q = _as_quat(q)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conj(q) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)`` (the inverse for unit quaternions)."""
    q = _as_quat(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q) -> np.ndarray:
    """Scale each quaternion to unit norm. Raises ``ValueError`` on a zero quaternion."""
    q = _as_quat(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(n)):
        raise ValueError("cannot normalise a zero or non-finite quaternion")
    return q / n


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vectors: the vector part of ``q (0, v) q*`` -> ``(..., 3)``.

    Computed in closed form, ``(w^2 - |u|^2) v + 2 (u.v) u + 2 w (u x v)``,
    which equals the quaternion sandwich exactly for any ``q`` (for a
    non-unit ``q`` the result is scaled by ``|q|^2``, as with the sandwich).
    """
    q = _as_quat(q)
    v = _as_vec3(v)
    w = q[..., :1]
    u = q[..., 1:]
    uv = np.sum(u * v, axis=-1, keepdims=True)
    uu = np.sum(u * u, axis=-1, keepdims=True)
    return (w * w - uu) * v + 2.0 * uv * u + 2.0 * w * np.cross(u, v)


def quat_from_axis_angle(axis, angle) -> np.ndarray:
    """Rotation of ``angle`` radians about ``axis`` (normalised here) -> ``(..., 4)``."""
    axis = _as_vec3(axis)
    angle = np.asarray(angle, dtype=np.float64)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("rotation axis must be non-zero")
    half = 0.5 * angle[..., None]
    return np.concatenate([np.cos(half) * np.ones_like(n), np.sin(half) * axis / n], axis=-1)


def quat_from_rotvec(rv) -> np.ndarray:
    """Quaternion ``exp(rv / 2)`` of a rotation vector ``(..., 3)`` (axis * angle)."""
    rv = _as_vec3(rv)
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * theta
    # sin(theta/2)/theta, with its series near 0
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    k = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * rv], axis=-1)


def quat_to_rotvec(q) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of a unit quaternion."""
    q = quat_normalize(q)
    q = np.where(q[..., :1] < 0, -q, q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    u = q[..., 1:]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    k = np.where(small, 2.0 / np.where(small, w, 1.0), angle / np.where(small, 1.0, s))
    return k * u


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions (``v_w = R @ v_d``)."""
    q = _as_quat(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def yaw_quat(yaw) -> np.ndarray:
    """Rotation by ``yaw`` radians about ``+z`` -> ``(..., 4)``."""
    yaw = np.asarray(yaw, dtype=np.float64)
    h = 0.5 * yaw
    z = np.zeros_like(h)
    return np.stack([np.cos(h), z, z, np.sin(h)], axis=-1)


def quat_yaw(q) -> np.ndarray:
    """Yaw (heading) angle in ``(-pi, pi]`` of ``q``: the z-angle of its Z-Y-X Euler decomposition.

    For ``q = yaw_quat(a)`` this returns ``a`` wrapped to ``(-pi, pi]``.
    Equivalently, the heading of the device x axis projected on the
    horizontal plane.
    """
    q = _as_quat(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_slerp(q0, q1, u) -> np.ndarray:
    """Spherical linear interpolation from ``q0`` (u=0) to ``q1`` (u=1), shortest path.

    ``q0``, ``q1`` ``(..., 4)`` and ``u`` broadcast together. Inputs are
    normalised; the result is unit norm. ``q1`` is negated where
    ``dot(q0, q1) < 0`` so the interpolation takes the short arc; nearly
    identical pairs fall back to normalised linear interpolation.
    """
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    u = np.asarray(u, dtype=np.float64)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)
    d = np.abs(d)
    d = np.clip(d, -1.0, 1.0)
    theta = np.arccos(d)
    sin_t = np.sin(theta)
    lin = sin_t < 1e-6
    safe = np.where(lin, 1.0, sin_t)
    w0 = np.where(lin, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(lin, u, np.sin(u * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def ronin_init_rotor(tango_ori0, start_calibration, game_rv0) -> np.ndarray:
    """RoNIN's ``init_rotor = tango_ori[0] * start_calibration * conj(game_rv[0])`` -> ``(4,)``.

    Maps the game-rotation-vector world frame onto the ground-truth (Tango)
    world frame; ``init_rotor * game_rv`` is the device orientation in the
    ground-truth frame (as in RoNIN's ``GlobSpeedSequence``; no
    normalisation is applied, exactly as RoNIN).
    """
    t = _as_quat(tango_ori0).reshape(4)
    c = _as_quat(start_calibration).reshape(4)
    g = _as_quat(game_rv0).reshape(4)
    return quat_mul(quat_mul(t, c), quat_conj(g))


def to_global_frame(rotor, game_rv, gyro, accel) -> np.ndarray:
    """Rotate device-frame IMU samples into the global frame (RoNIN features).

    ``ori = rotor * game_rv`` (``rotor`` ``(4,)``, ``game_rv`` ``(N, 4)``);
    returns float64 ``(N, 6)`` with columns ``[gyro_x, gyro_y, gyro_z,
    accel_x, accel_y, accel_z]`` = ``[ori gyro ori*, ori accel ori*]``.
    Gravity is kept in the acceleration (``+9.81`` on z at rest).
    """
    rotor = _as_quat(rotor)
    game_rv = _as_quat(game_rv)
    gyro = _as_vec3(gyro)
    accel = _as_vec3(accel)
    ori = quat_mul(rotor, game_rv)
    return np.concatenate([quat_rotate(ori, gyro), quat_rotate(ori, accel)], axis=-1)
