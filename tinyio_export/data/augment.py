"""Training augmentations that make a model carry over to other phones, people and carries.

A model trained on one building's walks with one phone held in front learns shortcuts that hold only there:
measured on other phones (issue 20), its speed followed the amplitude of the walker's vertical bounce (2 s std
of vertical acceleration 3.6 m/s^2 in the training walks, 0.8-1.4 elsewhere), not the gait. Each function here
breaks one such shortcut while keeping the label right:

* :func:`scale_dynamic_acceleration` -- the acceleration around its window mean (the bounce, surge and sway)
  scaled by a random factor per window, vertical and horizontal apart: amplitude stops telling speed, the
  step rhythm and waveform must;
* :func:`warped_batch` -- a window read at another rate (a faster or slower walk of the same shape): cadence,
  angular rate and velocity scale together (dynamic acceleration with the square), as physics says;
* :func:`tilt` -- a small random rotation about a horizontal axis: the phone's orientation estimate is never
  exact, so some gravity leaks into the horizontal channels;
* :func:`add_sensor_errors` -- per-window biases, a gravity-scale error and white noise of phone-grade IMUs.

All work on model-frame windows ``x`` (B, 6, T) float32 (gyro xyz, accel xyz; gravity on +z) and are pure
(a ``numpy.random.Generator`` passed in). :class:`Augmentation` holds the ranges; :func:`augment_batch`
applies them all, the order fixed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .windows import WindowSet


@dataclass(frozen=True)
class Augmentation:
    """Ranges of the augmentations (each factor log-uniform in ``[lo, hi]``); ``NONE`` turns them off."""

    vertical_scale: tuple[float, float] = (0.2, 1.6)  # dynamic vertical acceleration x this
    horizontal_scale: tuple[float, float] = (0.6, 1.6)  # ... horizontal, x this relative to the vertical factor
    rate_scale: tuple[float, float] = (0.8, 1.3)  # window read at this many times its speed (time warp)
    tilt_deg: float = 3.0  # std of the random tilt, degrees
    gyro_bias: float = 0.01  # rad/s, std per axis and window
    accel_bias: float = 0.1  # m/s^2, std per axis and window
    gravity_scale: float = 0.01  # std of the accelerometer's scale error (phones read |g| as 9.7-9.9)
    gyro_noise: float = 0.01  # rad/s, white noise std per sample
    accel_noise: float = 0.05  # m/s^2, white noise std per sample
    probability: float = 0.9  # share of the windows augmented (the rest stay as recorded)

    @property
    def enabled(self) -> bool:
        return self.probability > 0


NONE = Augmentation(probability=0.0)
ROBUST = Augmentation()
PRESETS = {"none": NONE, "robust": ROBUST}


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float], n: int) -> np.ndarray:
    lo, hi = bounds
    return np.exp(rng.uniform(np.log(lo), np.log(hi), n))


def scale_dynamic_acceleration(x: np.ndarray, vertical: np.ndarray, horizontal: np.ndarray) -> np.ndarray:
    """Accelerometer channels around their window mean scaled: vertical (z) by ``vertical`` (B,), x and y by
    ``horizontal`` (B,). The mean (gravity, and what a tilt leaks) is kept, so a still phone stays still."""
    x = x.copy()
    acc = x[:, 3:6]
    mean = acc.mean(axis=2, keepdims=True)
    scale = np.stack([horizontal, horizontal, vertical], axis=1)[:, :, None].astype(x.dtype)
    x[:, 3:6] = mean + (acc - mean) * scale
    return x


def _rotation_matrices(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rodrigues: (B, 3, 3) rotations by ``angles`` (B,) about unit ``axes`` (B, 3)."""
    k = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    kx = np.zeros((len(k), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx = kx - kx.transpose(0, 2, 1)
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3)[None] + s * kx + (1 - c) * (kx @ kx)


def tilt(x: np.ndarray, angles: np.ndarray, azimuths: np.ndarray) -> np.ndarray:
    """Rotate gyro and accel of each window by ``angles`` (B,) rad about the horizontal axis at ``azimuths``
    (B,) rad: the error of an orientation estimate that does not find gravity exactly."""
    axes = np.stack([np.cos(azimuths), np.sin(azimuths), np.zeros_like(azimuths)], axis=1)
    rot = _rotation_matrices(axes, angles).astype(x.dtype)
    x = x.copy()
    x[:, 0:3] = rot @ x[:, 0:3]
    x[:, 3:6] = rot @ x[:, 3:6]
    return x


def add_sensor_errors(x: np.ndarray, rng: np.random.Generator, aug: Augmentation) -> np.ndarray:
    """Per-window gyro and accelerometer biases, a gravity-scale error, and white noise (``aug``'s levels)."""
    b, _, n = x.shape
    x = x.copy()
    x[:, 3:6] *= (1.0 + aug.gravity_scale * rng.standard_normal((b, 1, 1))).astype(x.dtype)
    x[:, 0:3] += (aug.gyro_bias * rng.standard_normal((b, 3, 1))).astype(x.dtype)
    x[:, 3:6] += (aug.accel_bias * rng.standard_normal((b, 3, 1))).astype(x.dtype)
    x[:, 0:3] += (aug.gyro_noise * rng.standard_normal((b, 3, n))).astype(x.dtype)
    x[:, 3:6] += (aug.accel_noise * rng.standard_normal((b, 3, n))).astype(x.dtype)
    return x


def warped_batch(data: WindowSet, rows: np.ndarray, rates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Windows of ``data`` (B, 6, window) read ``rates`` (B,) times faster than recorded, and their targets.

    A window at rate ``r`` covers ``r * window`` recorded frames (as many as the sequence has after its start),
    linearly interpolated onto ``window`` samples; its gyro is x r and its dynamic acceleration x r^2 (the same
    motion, faster), its velocity x r (the mean of the targets at both ends of the span it covers).
    """
    w = data.window
    x = np.empty((len(rows), w, 6), dtype=np.float32)
    y = np.empty((len(rows), 2), dtype=np.float32)
    grid = np.arange(w, dtype=np.float64)
    for k, ((seq, start), r) in enumerate(zip(data.index[rows], rates)):
        feats, targets = data.features[seq], data.targets[seq]
        span = int(round(w * r))
        span = int(np.clip(span, 2, min(len(feats) - start, w + len(targets) - 1 - start)))
        r = (span - 1) / (w - 1)
        pos = start + grid * r
        lo = np.minimum(pos.astype(np.int64), len(feats) - 2)
        frac = (pos - lo)[:, None].astype(np.float32)
        seg = feats[lo] * (1 - frac) + feats[lo + 1] * frac
        mean = seg[:, 3:6].mean(axis=0, keepdims=True)
        seg[:, 0:3] *= r
        seg[:, 3:6] = mean + (seg[:, 3:6] - mean) * r * r
        x[k] = seg
        end = min(start + max(span - w, 0), len(targets) - 1)
        y[k] = 0.5 * (targets[start] + targets[end]) * r
    return x.transpose(0, 2, 1), y


def augment_batch(data: WindowSet, rows: np.ndarray, rng: np.random.Generator,
                  aug: Augmentation) -> tuple[np.ndarray, np.ndarray]:
    """A training batch of ``data`` at ``rows`` with every augmentation of ``aug`` applied to a random
    ``aug.probability`` share of its windows (time warp, dynamic-acceleration scaling, tilt, sensor errors)."""
    if not aug.enabled:
        return data.batch(rows)
    n = len(rows)
    chosen = rng.random(n) < aug.probability
    rates = np.where(chosen, _log_uniform(rng, aug.rate_scale, n), 1.0)
    x, y = warped_batch(data, rows, rates)
    plain_x, plain_y = data.batch(rows[~chosen])
    x[~chosen], y[~chosen] = plain_x, plain_y  # untouched windows exactly as recorded
    vertical = _log_uniform(rng, aug.vertical_scale, n)
    horizontal = np.clip(vertical * _log_uniform(rng, aug.horizontal_scale, n), None, max(aug.vertical_scale))
    angles = np.radians(aug.tilt_deg) * rng.standard_normal(n)
    azimuths = rng.uniform(0, 2 * np.pi, n)
    out = add_sensor_errors(tilt(scale_dynamic_acceleration(x, vertical, horizontal), angles, azimuths), rng, aug)
    x[chosen] = out[chosen]
    return x, y
