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

Dense ground truth in a frame that is not the estimate's (motion capture, a CSV's ``gt_x, gt_y`` beside a
phone's arbitrary yaw) is sampled every second and scored the same way (:func:`aligned_error`); and in
30 s pieces, each aligned on its own (:func:`windowed_error`), so a short loop is judged by its own shape
and length. :func:`compare_trajectories` puts the model, the step counter (:mod:`tinyio_runtime.pdr`)
and standing still side by side on the same ground-truth points. RoNIN's unaligned ATE / RTE / PDE stay
for RoNIN sequences, whose init rotor puts the estimate in the ground truth's frame.

Two ways to turn per-window velocities into positions:

* :func:`ronin_trajectory` -- RoNIN's ``recon_traj_with_preds`` (positions
  at every frame, by interpolation; RoNIN's evaluation convention);
* :func:`stream_trajectory` -- the runtime's streaming convention (one
  position per inference, at the end time of its window).
"""

from __future__ import annotations

from typing import Optional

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
    "sample_truth",
    "truth_points",
    "aligned_error",
    "window_pieces",
    "windowed_error",
    "compare_trajectories",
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


# --- aligned metrics for any ground truth, and the comparison with the baselines -------------------------------

TRUTH_SPACING_S = 1.0  # dense ground truth is sampled this often for the aligned metrics (a waypoint a second)
TRUTH_MAX_GAP_S = 0.5  # ... where it has samples this close on both sides (motion capture loses the body)
WINDOW_S = 30.0  # the sliding-window metrics' piece length
MIN_PIECE_POINTS = 3  # truth points a piece needs to be aligned on its own
ALIGNMENT = "best 2-D rotation + translation of each trajectory onto the ground truth (align_2d)"


def sample_truth(gt_t, gt_xy, t_from: float, t_to: float, spacing_s: float = TRUTH_SPACING_S,
                 max_gap_s: float = TRUTH_MAX_GAP_S):
    """Dense ground truth ``gt_t`` (G,) increasing, ``gt_xy`` (G, 2) as waypoints: ``(t (W,), xy (W, 2))``
    every ``spacing_s`` from ``t_from`` to ``t_to`` (clipped to the truth's span), linearly interpolated,
    leaving out the times inside a gap of the truth longer than ``max_gap_s``."""
    gt_t = np.asarray(gt_t, dtype=np.float64).reshape(-1)
    gt_xy = np.asarray(gt_xy, dtype=np.float64)
    if gt_t.shape[0] < 2:
        return np.zeros(0), np.zeros((0, 2))
    lo, hi = max(float(t_from), float(gt_t[0])), min(float(t_to), float(gt_t[-1]))
    if not hi >= lo:
        return np.zeros(0), np.zeros((0, 2))
    t = lo + np.arange(int(np.floor((hi - lo) / spacing_s + 1e-9)) + 1) * spacing_s
    right = np.clip(np.searchsorted(gt_t, t, side="left"), 0, gt_t.shape[0] - 1)
    left = np.clip(right - 1, 0, gt_t.shape[0] - 1)
    exact = gt_t[right] == t
    covered = exact | ((gt_t[right] - gt_t[left]) <= max_gap_s)
    t = t[covered]
    return t, interpolate_positions(gt_t, gt_xy, t)


def truth_points(gt_t, gt_xy, gt_kind: str, t_from: float, t_to: float):
    """The ground-truth points the aligned metrics use inside ``[t_from, t_to]``: waypoints as they are,
    dense truth sampled with :func:`sample_truth`. Returns ``(t (W,), xy (W, 2))``."""
    gt_t = np.asarray(gt_t, dtype=np.float64).reshape(-1)
    gt_xy = np.asarray(gt_xy, dtype=np.float64)
    if gt_kind == "waypoints":
        inside = (gt_t >= t_from) & (gt_t <= t_to)
        return gt_t[inside], gt_xy[inside]
    return sample_truth(gt_t, gt_xy, t_from, t_to)


def aligned_error(t_est, pos_est, truth_t, truth_xy) -> dict:
    """Error of a trajectory at ground-truth points after the best 2-D rotation + translation
    (:func:`waypoint_metrics`, its keys named for any truth): ``error`` (mean distance, m), ``error_median``,
    ``error_rms``, ``zero_velocity_error`` (standing at the first point, aligned the same way),
    ``error_ratio`` (error / zero_velocity_error), ``path_length_ratio`` (the estimate's chords between the
    points' times over the truth's), ``path_length_m``, ``points``, ``rotation_deg``, ``translation``.
    Raises ``ValueError`` when fewer than two points fall inside the estimate's span."""
    m = waypoint_metrics(t_est, pos_est, truth_t, truth_xy)
    return {"error": m["waypoint_error"], "error_median": m["waypoint_error_median"],
            "error_rms": m["waypoint_error_rms"], "zero_velocity_error": m["zero_velocity_error"],
            "error_ratio": m["error_ratio"], "path_length_ratio": m["path_length_ratio"],
            "path_length_m": m["path_length_m"], "points": m["waypoints"], "rotation_deg": m["rotation_deg"],
            "translation": m["translation"]}


def window_pieces(truth_t, window_s: float = WINDOW_S, min_points: int = MIN_PIECE_POINTS) -> list:
    """Index arrays of the consecutive, non-overlapping ``window_s`` pieces of the truth's time span (from
    its first point; whole pieces only) that hold at least ``min_points`` points."""
    truth_t = np.asarray(truth_t, dtype=np.float64).reshape(-1)
    if truth_t.shape[0] == 0 or not window_s > 0:
        return []
    t0 = truth_t[0]
    count = int(np.floor((truth_t[-1] - t0) / window_s + 1e-9))
    pieces = []
    for j in range(count):
        a, b = t0 + j * window_s, t0 + (j + 1) * window_s
        idx = np.flatnonzero((truth_t >= a) & ((truth_t < b) if j < count - 1 else (truth_t <= b)))
        if idx.shape[0] >= min_points:
            pieces.append(idx)
    return pieces


def windowed_error(t_est, pos_est, truth_t, truth_xy, window_s: float = WINDOW_S,
                   min_points: int = MIN_PIECE_POINTS) -> Optional[dict]:
    """The aligned error in ``window_s`` pieces (:func:`window_pieces`), each aligned on its own, so a short
    loop is judged by how its shape and length come out, not by the drift before it: ``error`` (the mean
    over pieces of each piece's mean aligned error, m), ``zero_velocity_error`` (the same for standing at each
    piece's first point), ``error_ratio`` (their ratio), ``error_ratio_median`` (the median of the pieces'
    own ratios), ``path_length_ratio`` (the estimate's chords over the truth's, summed over the pieces),
    ``pieces``, ``window_s``. None when no piece has ``min_points`` inside the estimate's span."""
    truth_t = np.asarray(truth_t, dtype=np.float64).reshape(-1)
    truth_xy = np.asarray(truth_xy, dtype=np.float64)
    t_est = np.asarray(t_est, dtype=np.float64).reshape(-1)
    inside = (truth_t >= t_est[0]) & (truth_t <= t_est[-1])
    truth_t, truth_xy = truth_t[inside], truth_xy[inside]
    rows = []
    for idx in window_pieces(truth_t, window_s, min_points):
        m = waypoint_metrics(t_est, pos_est, truth_t[idx], truth_xy[idx])
        rows.append((m["waypoint_error"], m["zero_velocity_error"], m["path_length_ratio"] * m["path_length_m"],
                     m["path_length_m"]))
    if not rows:
        return None
    err, zero, est_len, gt_len = (np.array(c, dtype=np.float64) for c in zip(*rows))
    with np.errstate(divide="ignore", invalid="ignore"):
        own = np.where(zero > 0, err / zero, np.nan)
    return {"error": float(err.mean()), "zero_velocity_error": float(zero.mean()),
            "error_ratio": float(err.mean() / zero.mean()) if zero.mean() > 0 else float("nan"),
            "error_ratio_median": float(np.nanmedian(own)) if np.isfinite(own).any() else float("nan"),
            "path_length_ratio": float(est_len.sum() / gt_len.sum()) if gt_len.sum() > 0 else float("nan"),
            "pieces": int(err.shape[0]), "window_s": float(window_s)}


def compare_trajectories(trajectories: dict, gt_t, gt_xy, gt_kind: str = "dense",
                         window_s: float = WINDOW_S) -> Optional[dict]:
    """Trajectories (``{name: (t (M,), xy (M, 2))}``, e.g. the model and the step counter) side by side with
    standing still, against the same ground-truth points (:func:`truth_points` over the span every
    trajectory covers), each aligned onto them (:data:`ALIGNMENT`): ``whole`` (:func:`aligned_error` per
    name, and ``standing_still``) and ``window`` (:func:`windowed_error` per name, and ``standing_still``;
    None when no piece is long enough). None when fewer than two truth points are covered by all."""
    if not trajectories:
        return None
    t_from = max(float(np.asarray(t)[0]) for t, _ in trajectories.values())
    t_to = min(float(np.asarray(t)[-1]) for t, _ in trajectories.values())
    pts_t, pts_xy = truth_points(gt_t, gt_xy, gt_kind, t_from, t_to)
    if pts_t.shape[0] < 2:
        return None
    whole = {name: aligned_error(t, xy, pts_t, pts_xy) for name, (t, xy) in trajectories.items()}
    first = next(iter(whole.values()))
    whole["standing_still"] = {"error": first["zero_velocity_error"]}
    window = {name: windowed_error(t, xy, pts_t, pts_xy, window_s) for name, (t, xy) in trajectories.items()}
    if any(w is None for w in window.values()):
        window_out = None
    else:
        w0 = next(iter(window.values()))
        window_out = {**window, "standing_still": {"error": w0["zero_velocity_error"]}, "pieces": w0["pieces"],
                      "window_s": w0["window_s"]}
    return {"aligned": True, "alignment": ALIGNMENT,
            "truth": "waypoints" if gt_kind == "waypoints" else f"dense, sampled every {TRUTH_SPACING_S:g} s",
            "points": int(pts_t.shape[0]), "span_s": float(pts_t[-1] - pts_t[0]), "whole": whole,
            "window": window_out}
