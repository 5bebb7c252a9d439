"""Speed calibration for dead reckoning: one output gain fitted on waypoint walks, folded into the last layer.

A network trained with MSE on one window at a time predicts the conditional mean velocity of that window;
where the window alone leaves the walking direction uncertain, that mean is shorter than the true velocity
(averaging directions shortens the vector). Summed over a walk, the shortfall does not cancel: measured on
the real training walks, the integrated path between waypoints came out ~0.8 of the waypoint polyline. The
fix is one scalar: the least-squares gain between the estimated and the true distances between consecutive
waypoints, ``g = sum(d * d_hat) / sum(d_hat ** 2)``, fitted on training walks (never on held-out ones) and
folded into the final Linear layer, so the model stays a plain TinyIO (or R-ResNet) and every export carries it.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch import nn

from tinyio_runtime.metrics import interpolate_positions, stream_trajectory
from tinyio_runtime.reckoner import segment_windows

from .data.waypoints import WaypointWalk

MIN_GAIN, MAX_GAIN = 0.5, 2.0  # outside this the model is not fit for calibration: refuse, do not hide it

Predictor = Callable[[np.ndarray], np.ndarray]


class SpeedGainError(ValueError):
    """No usable waypoint distances, or a gain outside the plausible range."""


def chord_lengths(predict: Predictor, walk: WaypointWalk, window: int, step: int,
                  rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(true, estimated) distances between consecutive waypoints the walk's streamed estimate covers."""
    X, t_end = segment_windows(walk.segments, window, step)
    if len(X) < 2:
        return np.zeros(0), np.zeros(0)
    v = np.asarray(predict(X), dtype=np.float64)
    dt = step / rate_hz
    pos = stream_trajectory(v, dt, (0.0, 0.0))
    t_est = np.concatenate([[t_end[0] - dt], t_end])
    inside = (walk.wp_t >= t_est[0]) & (walk.wp_t <= t_est[-1])
    if np.count_nonzero(inside) < 2:
        return np.zeros(0), np.zeros(0)
    est = interpolate_positions(t_est, pos, walk.wp_t[inside])
    true = np.linalg.norm(np.diff(walk.wp_xy[inside], axis=0), axis=1)
    return true, np.linalg.norm(np.diff(est, axis=0), axis=1)


def fit_speed_gain(predict: Predictor, walks: list[WaypointWalk], window: int = 200, step: int = 10,
                   rate_hz: float = 200.0) -> dict:
    """The least-squares gain of estimated waypoint distances onto the true ones, with what it was fitted on."""
    true, est = [], []
    for walk in walks:
        d, d_hat = chord_lengths(predict, walk, window, step, rate_hz)
        true.append(d)
        est.append(d_hat)
    d, d_hat = np.concatenate(true), np.concatenate(est)
    if not d.size or not np.sum(d_hat ** 2) > 0:
        raise SpeedGainError("no waypoint distance covered by an estimate: nothing to calibrate on")
    gain = float(np.sum(d * d_hat) / np.sum(d_hat ** 2))
    if not MIN_GAIN <= gain <= MAX_GAIN:
        raise SpeedGainError(f"fitted speed gain {gain:.3f} is outside [{MIN_GAIN}, {MAX_GAIN}]: the model does not "
                             "track these walks well enough to be calibrated on them")
    return {"gain": gain, "walks": len(walks), "distances": int(d.size), "metres": float(d.sum()),
            "ratio_before": float(d_hat.sum() / d.sum()), "window": window, "step": step}


def output_layer(model: nn.Module) -> nn.Linear:
    """The model's last Linear layer: its output is the velocity, so scaling it scales the prediction exactly."""
    linears = [m for m in model.modules() if isinstance(m, nn.Linear)]
    if not linears:
        raise SpeedGainError("the model has no Linear output layer to fold a gain into")
    return linears[-1]


def apply_speed_gain(model: nn.Module, gain: float) -> nn.Module:
    """Scale the model's output by ``gain`` in place (weights and bias of the last Linear); returns the model."""
    layer = output_layer(model)
    with torch.no_grad():
        layer.weight.mul_(gain)
        if layer.bias is not None:
            layer.bias.mul_(gain)
    return model
