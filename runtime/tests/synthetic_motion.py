"""Synthetic phone motion with a known answer, for the orientation filter and the step counter tests.

The true orientation is integrated from the body rates with the same step convention the filter uses
(``q[i] = q[i-1] * exp(w[i] dt / 2)``), so a perfect gyro reproduces it exactly; the accelerometer is the
specific force ``R^T (g z + a_world)`` in the device frame.
"""

from __future__ import annotations

import numpy as np

from tinyio_runtime.frames import quat_conj, quat_from_rotvec, quat_mul, quat_rotate

G = 9.80665


def integrate_body_rates(q0, rates, dt: float) -> np.ndarray:
    """(N, 4) orientations from ``q0`` (4,) and body rates (N, 3) rad/s: ``q[0] = q0``,
    ``q[i] = q[i-1] * exp(rates[i] dt / 2)``."""
    steps = quat_from_rotvec(np.asarray(rates, np.float64) * dt)
    q = np.empty((steps.shape[0], 4))
    q[0] = np.asarray(q0, np.float64)
    for i in range(1, steps.shape[0]):
        q[i] = quat_mul(q[i - 1], steps[i])
        q[i] /= np.linalg.norm(q[i])
    return q


def specific_force(q, accel_world) -> np.ndarray:
    """Accelerometer reading (N, 3), device frame, +g up at rest, for orientations ``q`` (N, 4) and the
    device's acceleration in the world frame (N, 3)."""
    f_world = np.asarray(accel_world, np.float64) + np.array([0.0, 0.0, G])
    return quat_rotate(quat_conj(q), f_world)


def tumbling_rates(t, amplitude: float = 1.0) -> np.ndarray:
    """Body rates (N, 3) that turn the phone about all three axes (incommensurate sines), rad/s."""
    t = np.asarray(t, np.float64)
    return amplitude * np.stack([np.sin(2 * np.pi * 0.13 * t + 0.3),
                                 0.8 * np.sin(2 * np.pi * 0.21 * t + 1.1),
                                 0.6 * np.sin(2 * np.pi * 0.07 * t + 2.0)], axis=1)


def walking_accel_world(t, step_hz: float = 2.0, vertical: float = 2.5, horizontal: float = 1.0) -> np.ndarray:
    """A walk's world-frame acceleration (N, 3): a vertical bounce at the step frequency and a forward and
    sideways sway (zero mean over a stride), m/s^2."""
    t = np.asarray(t, np.float64)
    w = 2 * np.pi * step_hz
    return np.stack([horizontal * np.sin(w * t + 0.5), 0.5 * horizontal * np.sin(0.5 * w * t),
                     vertical * np.sin(w * t)], axis=1)
