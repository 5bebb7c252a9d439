"""Synthetic phone motion with a known answer, for the orientation filter and the step counter tests.

The true orientation is integrated from the body rates with the same step convention the filter uses
(``q[i] = q[i-1] * exp(w[i] dt / 2)``), so a perfect gyro reproduces it exactly; the accelerometer is the
specific force ``R^T (g z + a_world)`` in the device frame.
"""

from __future__ import annotations

import numpy as np

from tinyio_runtime.frames import quat_conj, quat_from_axis_angle, quat_from_rotvec, quat_mul, quat_rotate, yaw_quat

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


def gait(legs, cadence_hz=2.0, pause_s=2.0, bounce=2.5, carry=None, seed=0, step_m=0.7, rate=200.0):
    """Walk ``legs`` = [(steps, heading_deg), ...], turning then standing ``pause_s`` between legs.

    The vertical acceleration is one sine period per step (one |a| peak per step), plus a forward sway;
    ``carry`` (4,) is the phone's orientation relative to the walker (default: texting, pitched 40 deg).
    Returns ``t`` (N,), ``accel`` (N, 3), ``q`` (N, 4) and the walker's position ``xy`` (N, 2): ``step_m`` a
    step at a steady speed while walking.
    """
    rng = np.random.default_rng(seed)
    carry = quat_from_axis_angle([1.0, 0.0, 0.0], np.radians(40.0)) if carry is None else np.asarray(carry)
    t_parts, acc_parts, q_parts, xy_parts = [], [], [], []
    t0, here = 0.0, np.zeros(2)

    def add(duration, heading_deg, walking):
        nonlocal t0, here
        t = t0 + np.arange(int(round(duration * rate))) / rate
        tau = t - t0
        world = np.zeros((t.size, 3))
        if walking:
            w = 2 * np.pi * cadence_hz
            head = np.radians(heading_deg)
            world[:, 2] = bounce * np.sin(w * tau)
            fwd = 0.8 * np.sin(w * tau + 1.0)
            world[:, 0], world[:, 1] = fwd * np.cos(head), fwd * np.sin(head)
        # the phone's y axis faces the walking direction before the carry's tilt
        q = np.repeat(quat_mul(yaw_quat(np.radians(heading_deg) - np.pi / 2), carry)[None], t.size, axis=0)
        speed = step_m * cadence_hz if walking else 0.0
        head = np.radians(heading_deg)
        xy = here + speed * tau[:, None] * np.array([np.cos(head), np.sin(head)])
        here = here + speed * (tau[-1] + 1.0 / rate) * np.array([np.cos(head), np.sin(head)])
        xy_parts.append(xy)
        t_parts.append(t)
        acc_parts.append(specific_force(q, world) + rng.normal(0.0, 0.05, (t.size, 3)))
        q_parts.append(q)
        t0 = t[-1] + 1.0 / rate

    add(pause_s, legs[0][1], False)
    for k, (steps, heading) in enumerate(legs):
        add(steps / cadence_hz, heading, True)
        add(pause_s, legs[min(k + 1, len(legs) - 1)][1], False)  # turning in place, then standing
    return np.concatenate(t_parts), np.concatenate(acc_parts), np.concatenate(q_parts), np.concatenate(xy_parts)
