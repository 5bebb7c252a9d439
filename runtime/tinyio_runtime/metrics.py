"""Trajectory reconstruction and error metrics (numpy only).

Metric definitions follow RoNIN (``source/metric.py``):

* **ATE** -- RMSE over all ``N x 2`` coordinates, no alignment.
* **RTE** -- RMSE of the drift over windows of ``delta`` frames
  (``compute_ate_rte`` with ``pred_per_min=12000``, i.e. one minute at 200 Hz;
  shorter sequences use ``delta = N - 1`` and scale by ``12000 / N``).
* **PDE** -- final position error divided by ground-truth path length.

Both ``est`` and ``gt`` passed to the metrics are ``(N, 2)`` (or ``(N, D)``)
positions sampled at the *same* times (RoNIN: every IMU frame of the
sequence, the output of :func:`ronin_trajectory`).

Sparse ground truth (waypoints a surveyor marked while walking, in a floor map's frame, which is not the
estimate's east-north-up frame): :func:`waypoint_metrics` -- the error at the waypoints after the best
2-D rotation + translation (:func:`align_2d`), the path-length ratio, and the zero-velocity baseline
aligned the same way.

Two ways to turn per-window velocities into positions:

* :func:`ronin_trajectory` -- RoNIN's ``recon_traj_with_preds`` (positions
  at every frame, by interpolation; RoNIN's evaluation convention);
* :func:`stream_trajectory` -- the runtime's streaming convention (one
  position per inference, at the end time of its window).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ate",
    "rte",
    "pde",
    "ronin_trajectory",
    "stream_trajectory",
    "interpolate_positions",
    "trajectory_metrics",
    "align_2d",
    "apply_align",
    "path_length",
    "waypoint_metrics",
]


def _pair(est, gt):
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape or est.ndim != 2:
        raise ValueError(f"est and gt must be (N, D) arrays of equal shape, got {est.shape} and {gt.shape}")
    if est.shape[0] == 0:
        raise ValueError("empty trajectory")
    return est, gt


def ate(est, gt) -> float:
    """Absolute trajectory error: ``sqrt(mean((est - gt)**2))`` over all entries, no alignment.

    ``est``, ``gt``: ``(N, 2)`` positions at the same N times.
    """
    est, gt = _pair(est, gt)
    return float(np.sqrt(np.mean((est - gt) ** 2)))


def _rte_delta(est, gt, delta: int) -> float:
    err = est[delta:] + gt[:-delta] - est[:-delta] - gt[delta:]
    return float(np.sqrt(np.mean(err**2)))


def rte(est, gt, frames_per_minute: int = 12000) -> float:
    """Relative trajectory error, RoNIN ``compute_ate_rte``.

    ``est``, ``gt``: ``(N, 2)`` positions at the same N (per-frame) times.
    If ``N < frames_per_minute``: ``delta = N - 1`` and the result is scaled
    by ``frames_per_minute / N``; otherwise ``delta = frames_per_minute``.
    For a given delta: ``sqrt(mean(err**2))`` with
    ``err = est[d:] + gt[:-d] - est[:-d] - gt[d:]``. Needs ``N >= 2``.
    (At exactly ``N == frames_per_minute`` RoNIN's code yields NaN from an
    empty slice; here the short-sequence rule is used, with ratio 1.)
    """
    est, gt = _pair(est, gt)
    n = est.shape[0]
    frames_per_minute = int(frames_per_minute)
    if frames_per_minute < 1:
        raise ValueError("frames_per_minute must be >= 1")
    if n < 2:
        raise ValueError("RTE needs at least 2 positions")
    if n <= frames_per_minute:
        return _rte_delta(est, gt, n - 1) * (frames_per_minute / n)
    return _rte_delta(est, gt, frames_per_minute)


def pde(est, gt) -> float:
    """Position drift error: ``||est[-1] - gt[-1]|| / sum_k ||gt[k+1] - gt[k]||``.

    ``est``, ``gt``: ``(N, 2)`` positions at the same N times. Raises
    ``ValueError`` if the ground-truth path length is zero.
    """
    est, gt = _pair(est, gt)
    length = float(np.sum(np.linalg.norm(np.diff(gt, axis=0), axis=1)))
    if not length > 0.0:
        raise ValueError("PDE undefined: ground-truth path length is zero")
    return float(np.linalg.norm(est[-1] - gt[-1]) / length)


def ronin_trajectory(ts, window_starts, velocities, origin_xy) -> np.ndarray:
    """RoNIN ``recon_traj_with_preds``: per-window velocities -> positions at every frame.

    ``ts`` ``(N,)`` frame times, ``window_starts`` ``(M,)`` frame indices
    (``M >= 2``, increasing), ``velocities`` ``(M, 2)``, ``origin_xy`` ``(2,)``.
    ``dts = mean(ts[ind[1:]] - ts[ind[:-1]])``; positions ``origin``,
    ``origin + cumsum(v * dts)``, last repeated, placed at times
    ``[ts[0] - 1e-6, ts[ind], ts[-1] + 1e-6]`` and linearly interpolated at
    ``ts``. Note RoNIN puts the position after window k at the window's
    *start* time ``ts[ind[k]]``. Returns ``(N, 2)``.
    """
    ts = np.asarray(ts, dtype=np.float64).reshape(-1)
    ind = np.asarray(window_starts).reshape(-1)
    if not np.issubdtype(ind.dtype, np.integer):
        if not np.all(ind == np.round(ind)):
            raise ValueError("window_starts must be integer frame indices")
        ind = ind.astype(np.int64)
    v = np.asarray(velocities, dtype=np.float64)
    origin = np.asarray(origin_xy, dtype=np.float64).reshape(-1)[:2]
    if v.ndim != 2 or v.shape[1] < 2 or v.shape[0] != ind.shape[0]:
        raise ValueError(f"velocities must be (M, 2) with M = len(window_starts) = {ind.shape[0]}, got {v.shape}")
    if ind.shape[0] < 2:
        raise ValueError("ronin_trajectory needs at least 2 windows")
    if ind.min() < 0 or ind.max() >= ts.shape[0]:
        raise ValueError("window_starts out of range of ts")
    dts = np.mean(ts[ind[1:]] - ts[ind[:-1]])
    m = v.shape[0]
    pos = np.zeros((m + 2, 2))
    pos[0] = origin
    pos[1:-1] = np.cumsum(v[:, :2] * dts, axis=0) + origin
    pos[-1] = pos[-2]
    ts_ext = np.concatenate([[ts[0] - 1e-6], ts[ind], [ts[-1] + 1e-6]])
    if np.any(np.diff(ts_ext) <= 0):
        raise ValueError("ts[window_starts] must be strictly increasing")
    return np.stack([np.interp(ts, ts_ext, pos[:, k]) for k in range(2)], axis=1)


def stream_trajectory(velocities, step_seconds, origin_xy) -> np.ndarray:
    """Streaming convention: ``p_0 = origin``, ``p_n = p_{n-1} + v_n * step_seconds``.

    ``velocities`` ``(M, 2)``; returns ``(M + 1, 2)``: the origin, then one
    position per inference, to be placed at that window's end time.
    """
    v = np.asarray(velocities, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] < 2:
        raise ValueError(f"velocities must be (M, 2), got {v.shape}")
    origin = np.asarray(origin_xy, dtype=np.float64).reshape(-1)[:2]
    out = np.empty((v.shape[0] + 1, 2))
    out[0] = origin
    out[1:] = origin + np.cumsum(v[:, :2] * float(step_seconds), axis=0)
    return out


def interpolate_positions(t_est, pos_est, t_query) -> np.ndarray:
    """Linearly interpolate positions ``pos_est`` ``(M, 2)`` at times ``t_est`` onto ``t_query``.

    Clamped at the ends (values before/after the first/last estimate equal
    the first/last estimate). ``t_est`` must be increasing. Returns
    ``(len(t_query), 2)``.
    """
    t_est = np.asarray(t_est, dtype=np.float64).reshape(-1)
    pos_est = np.asarray(pos_est, dtype=np.float64)
    t_query = np.asarray(t_query, dtype=np.float64).reshape(-1)
    if pos_est.ndim != 2 or pos_est.shape[0] != t_est.shape[0] or pos_est.shape[0] == 0:
        raise ValueError(f"pos_est must be (len(t_est), 2), got {pos_est.shape}")
    if np.any(np.diff(t_est) < 0):
        raise ValueError("t_est must be non-decreasing")
    return np.stack([np.interp(t_query, t_est, pos_est[:, k]) for k in range(pos_est.shape[1])], axis=1)


def trajectory_metrics(est, gt, frames_per_minute: int = 12000) -> dict:
    """``dict(ate=..., rte=..., pde=...)`` for ``(N, 2)`` ``est``/``gt`` at the same times."""
    return {
        "ate": ate(est, gt),
        "rte": rte(est, gt, frames_per_minute=frames_per_minute),
        "pde": pde(est, gt),
    }


def align_2d(est_xy, gt_xy):
    """The proper rotation ``R`` (2, 2) and translation ``t`` (2,) minimising ``sum ||R est + t - gt||^2``.

    Kabsch / Umeyama without scale, closed form in 2-D: on centred points the best angle is
    ``atan2(sum(est x gt), sum(est . gt))``, so ``det R = +1`` always (never a reflection). ``est_xy``,
    ``gt_xy``: ``(N, 2)`` corresponding points, ``N >= 1`` (one point, or all estimates equal: ``R = I``
    and ``t`` moves the estimates' centroid onto the ground truth's).
    """
    est, gt = _pair(est_xy, gt_xy)
    if est.shape[1] != 2:
        raise ValueError(f"align_2d needs (N, 2) points, got {est.shape}")
    ce, cg = est.mean(axis=0), gt.mean(axis=0)
    e, g = est - ce, gt - cg
    cross = float(np.sum(e[:, 0] * g[:, 1] - e[:, 1] * g[:, 0]))
    dot = float(np.sum(e[:, 0] * g[:, 0] + e[:, 1] * g[:, 1]))
    theta = np.arctan2(cross, dot)  # atan2(0, 0) = 0: the identity when there is nothing to turn
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    return rot, cg - rot @ ce


def apply_align(rot, t, xy) -> np.ndarray:
    """``R xy + t`` for points ``xy`` (N, 2) (the transform :func:`align_2d` returns)."""
    return np.asarray(xy, dtype=np.float64) @ np.asarray(rot, dtype=np.float64).T + np.asarray(t, np.float64)


def path_length(xy) -> float:
    """Length of the polyline through ``xy`` (N, 2), metres."""
    xy = np.asarray(xy, dtype=np.float64)
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))) if xy.shape[0] > 1 else 0.0


def waypoint_metrics(t_est, pos_est, wp_t, wp_xy) -> dict:
    """Error of a trajectory against sparse waypoints, after the best 2-D rotation + translation.

    ``t_est`` (M,) increasing, ``pos_est`` (M, 2); ``wp_t`` (W,) increasing, ``wp_xy`` (W, 2). Uses the
    waypoints inside ``[t_est[0], t_est[-1]]`` (at least 2, else ``ValueError``), the estimate linearly
    interpolated at their times, aligned onto them with :func:`align_2d`. Returns:

    * ``waypoint_error`` -- mean distance at the waypoints after alignment (m); also ``_median``, ``_rms``;
    * ``zero_velocity_error`` -- the same for the walker standing at the first waypoint (aligned the same
      way, i.e. at the waypoints' centroid), and ``error_ratio = waypoint_error / zero_velocity_error``
      (< 1: better than standing still);
    * ``path_length_ratio`` -- the estimate's length, sampled at the waypoint times, over the waypoint
      polyline's length: the headline, because both are chords between the same instants (the surveyor
      walked mostly straight between waypoints; the full estimate also counts the sway in between, which
      the polyline cuts off); ``path_length_ratio_full`` -- the full estimate between the first and last
      used waypoint times over the same polyline length;
    * ``waypoints`` (count used), ``path_length_m`` (polyline), ``rotation_deg``, ``translation`` (the
      alignment, map frame).
    """
    t_est = np.asarray(t_est, dtype=np.float64).reshape(-1)
    pos_est = np.asarray(pos_est, dtype=np.float64)
    wp_t = np.asarray(wp_t, dtype=np.float64).reshape(-1)
    wp_xy = np.asarray(wp_xy, dtype=np.float64)
    if wp_xy.shape != (wp_t.shape[0], 2):
        raise ValueError(f"wp_xy must be (len(wp_t), 2), got {wp_xy.shape}")
    if t_est.shape[0] == 0:
        raise ValueError("empty trajectory")
    inside = (wp_t >= t_est[0]) & (wp_t <= t_est[-1])
    if np.count_nonzero(inside) < 2:
        raise ValueError(f"{np.count_nonzero(inside)} waypoint(s) inside the estimate's time span; need 2")
    wt, gt = wp_t[inside], wp_xy[inside]
    est = interpolate_positions(t_est, pos_est, wt)
    rot, shift = align_2d(est, gt)
    err = np.linalg.norm(apply_align(rot, shift, est) - gt, axis=1)
    standing = np.repeat(gt[:1], gt.shape[0], axis=0)
    zr, zt = align_2d(standing, gt)
    zero_err = np.linalg.norm(apply_align(zr, zt, standing) - gt, axis=1)
    length = path_length(gt)
    span = (t_est > wt[0]) & (t_est < wt[-1])
    full = np.concatenate([est[:1], pos_est[span], est[-1:]])

    def ratio(a: float) -> float:
        return a / length if length > 0 else float("nan")

    zero_mean = float(np.mean(zero_err))
    mean_err = float(np.mean(err))
    return {
        "waypoint_error": mean_err,
        "waypoint_error_median": float(np.median(err)),
        "waypoint_error_rms": float(np.sqrt(np.mean(err**2))),
        "zero_velocity_error": zero_mean,
        "error_ratio": mean_err / zero_mean if zero_mean > 0 else float("nan"),
        "path_length_ratio": ratio(path_length(est)),
        "path_length_ratio_full": ratio(path_length(full)),
        "path_length_m": length,
        "waypoints": int(wt.shape[0]),
        "rotation_deg": float(np.degrees(np.arctan2(rot[1, 0], rot[0, 0]))),
        "translation": [float(shift[0]), float(shift[1])],
    }
