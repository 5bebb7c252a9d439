"""Replay a whole recording through a DeadReckoner, as a phone would stream it, and score the result.

Shared by the `tinyio-reckon` CLI and tinyio_export's deploy job. Only numpy and the runtime itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from . import metrics, timebase
from .io import Recording
from .reckoner import DeadReckoner, ReckonerStats


@dataclass
class ReplayResult:
    """``t_est`` (M+1,) and ``pos`` (M+1, 2): the origin row, one step before the first estimate, then
    one position per inference (the streaming convention), shifted onto the ground truth's start where
    there is ground truth (dense: its position at ``t_est[0]``; waypoints: interpolated between them at
    ``t_est[0]``, the first waypoint when the estimate starts before it). ``metrics`` is None without
    ground truth: ATE/RTE/PDE for dense ground truth, :func:`~tinyio_runtime.metrics.waypoint_metrics` for
    waypoints (``gt_kind`` says which)."""

    t_est: np.ndarray
    pos: np.ndarray
    elapsed_s: float
    duration_s: float
    stats: ReckonerStats
    origin: np.ndarray
    metrics: Optional[dict]
    gt_kind: str = "dense"

    @property
    def realtime_factor(self) -> Optional[float]:
        return self.duration_s / self.elapsed_s if self.elapsed_s > 0 else None


def frames_per_minute(gt_t: np.ndarray) -> int:
    """Ground-truth frames in one minute at the ground truth's measured rate (RoNIN: 12000 at 200 Hz)."""
    return timebase.frames_per_minute(gt_t)


def score(t_est, pos, gt_t, gt_xy, frames_per_min: Optional[int] = None) -> Optional[dict]:
    """ATE, RTE, PDE of a streamed trajectory against ground truth, at the ground-truth times it spans."""
    m = (gt_t >= t_est[0]) & (gt_t <= t_est[-1])
    if np.count_nonzero(m) < 2:
        return None
    est = metrics.interpolate_positions(t_est, pos, gt_t[m])
    gt = gt_xy[m]
    fpm = frames_per_min or frames_per_minute(gt_t)
    out = {"ate": metrics.ate(est, gt), "rte": metrics.rte(est, gt, fpm), "frames_per_minute": fpm}
    try:
        out["pde"] = metrics.pde(est, gt)
    except ValueError:
        out["pde"] = float("nan")
    out["gt_points"] = int(np.count_nonzero(m))
    return out


def score_waypoints(t_est, pos, wp_t, wp_xy) -> Optional[dict]:
    """:func:`~tinyio_runtime.metrics.waypoint_metrics` of a streamed trajectory; None when fewer than two
    waypoints fall inside its time span."""
    try:
        return metrics.waypoint_metrics(t_est, pos, wp_t, wp_xy)
    except ValueError:
        return None


def replay(reckoner: DeadReckoner, rec: Recording, *, chunk_seconds: float = 5.0,
           progress: Optional[Callable[[int], None]] = None) -> Optional[ReplayResult]:
    """Stream ``rec`` through ``reckoner`` in chunks (any chunking gives the same result); None when the
    recording gave no estimate (too short, or nothing usable)."""
    n = len(rec)
    chunk = max(int(reckoner.rate * chunk_seconds), 1)
    pieces = []
    start = time.perf_counter()
    for a in range(0, n, chunk):
        b = min(a + chunk, n)
        out = reckoner.push_many(rec.t[a:b], rec.gyro[a:b], rec.accel[a:b], rec.game_rv[a:b])
        if out.shape[0]:
            pieces.append(out)
        if progress is not None:
            progress(b)
    elapsed = time.perf_counter() - start
    if not pieces:
        return None
    est = np.concatenate(pieces)
    t_est = np.concatenate([[est[0, 0] - reckoner.step_seconds], est[:, 0]])
    pos = np.vstack([[0.0, 0.0], est[:, 1:3]])
    origin = np.zeros(2)
    result_metrics = None
    if rec.has_gt:
        origin = metrics.interpolate_positions(rec.gt_t, rec.gt_xy, t_est[:1])[0]
        pos = pos + origin
        if rec.gt_kind == "waypoints":
            result_metrics = score_waypoints(t_est, pos, rec.gt_t, rec.gt_xy)
        else:
            # RTE over one minute of ground-truth frames at their measured rate (RoNIN's 12000 at 200 Hz)
            result_metrics = score(t_est, pos, rec.gt_t, rec.gt_xy)
    return ReplayResult(t_est=t_est, pos=pos, elapsed_s=elapsed, duration_s=rec.duration, stats=reckoner.stats,
                        origin=origin, metrics=result_metrics, gt_kind=rec.gt_kind)
