"""Replay a whole recording through a DeadReckoner, as a phone would stream it, and score the result.

Shared by the `tinyio-reckon` CLI and tinyio_export's deploy job. Only numpy and the runtime itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from . import metrics, pdr, timebase
from .reckoner import DeadReckoner, ReckonerStats
from .recording import Recording

MODEL_NAME, PDR_NAME = "model", "pdr"  # the keys of the baselines' comparison


@dataclass
class ReplayResult:
    """``t_est`` (M+1,) and ``pos`` (M+1, 2): the origin row, one step before the first estimate, then
    one position per inference (the streaming convention), shifted onto the ground truth's start where
    there is ground truth (dense: its position at ``t_est[0]``; waypoints: interpolated between them at
    ``t_est[0]``, the first waypoint when the estimate starts before it). ``metrics`` is None without
    ground truth (:func:`score_recording`: ``metrics["aligned"]`` says whether the estimate was aligned).
    ``baselines``: the model beside the step counter and standing still (:func:`baseline_comparison`),
    ``pdr`` the step counter's trajectory; both None without ground truth or when not asked for."""

    t_est: np.ndarray
    pos: np.ndarray
    elapsed_s: float
    duration_s: float
    stats: ReckonerStats
    origin: np.ndarray
    metrics: Optional[dict]
    gt_kind: str = "dense"
    baselines: Optional[dict] = None
    pdr: Optional[pdr.PDRResult] = None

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


def score_recording(t_est, pos, rec: Recording, frames_per_min: Optional[int] = None) -> Optional[dict]:
    """The metrics of a trajectory against ``rec``'s ground truth, None without (or without overlap):

    * waypoints: :func:`score_waypoints` (aligned);
    * dense, with a rotor (RoNIN: the estimate is in the ground truth's frame): RoNIN's unaligned ATE, RTE,
      PDE (:func:`score`);
    * dense without one (a CSV's or a motion capture's frame, the phone's arbitrary yaw): the aligned error
      (:func:`~tinyio_runtime.metrics.aligned_error` on the truth sampled every second), with the
      unaligned figures under ``"unaligned"`` only for reference.

    ``"aligned"`` says which; ``frames_per_min`` is RTE's window (default: a minute at the truth's rate).
    """
    if not rec.has_gt:
        return None
    if rec.gt_kind == "waypoints":
        out = score_waypoints(t_est, pos, rec.gt_t, rec.gt_xy)
        return None if out is None else {**out, "aligned": True}
    # RTE over one minute of ground-truth frames at their measured rate (RoNIN's 12000 at 200 Hz)
    unaligned = score(t_est, pos, rec.gt_t, rec.gt_xy, frames_per_min)
    if rec.rotor is not None:
        return None if unaligned is None else {**unaligned, "aligned": False}
    pts_t, pts_xy = metrics.truth_points(rec.gt_t, rec.gt_xy, "dense", t_est[0], t_est[-1])
    if pts_t.shape[0] < 2:
        return None
    return {**metrics.aligned_error(t_est, pos, pts_t, pts_xy), "aligned": True, "unaligned": unaligned}


def baseline_comparison(t_est, pos, rec: Recording, *, step_length_model: str = "fixed",
                        window_s: float = metrics.WINDOW_S):
    """The model's trajectory beside the step counter's (:func:`tinyio_runtime.pdr.recording_pdr`, the same
    orientation and rotor) and standing still, aligned on the same ground-truth points, whole walk and
    ``window_s`` pieces (:func:`tinyio_runtime.metrics.compare_trajectories`). Returns ``(comparison,
    pdr_result)``; the comparison is None without ground truth or overlap, and also holds ``"pdr"``: the
    step counter's steps, distance, length model and definition."""
    if not rec.has_gt or rec.game_rv is None:
        return None, None
    try:
        steps = pdr.recording_pdr(rec, step_length_model=step_length_model)
    except ValueError:  # fewer than two finite time stamps: nothing to count, the model's metrics stand alone
        return None, None
    origin = metrics.interpolate_positions(rec.gt_t, rec.gt_xy, steps.t[:1])[0]
    steps.xy = steps.xy + origin
    comparison = metrics.compare_trajectories({MODEL_NAME: (t_est, pos), PDR_NAME: (steps.t, steps.xy)},
                                              rec.gt_t, rec.gt_xy, rec.gt_kind, window_s)
    if comparison is not None:
        comparison["pdr"] = {"steps": steps.steps, "distance_m": steps.distance, "axis": "xyz"[steps.axis],
                             "step_length_model": steps.step_length_model, "definition": pdr.describe(
                                 steps.step_length_model)}
    return comparison, steps


def replay(reckoner: DeadReckoner, rec: Recording, *, chunk_seconds: float = 5.0,
           progress: Optional[Callable[[int], None]] = None, baselines: bool = True,
           step_length_model: str = "fixed", window_s: float = metrics.WINDOW_S) -> Optional[ReplayResult]:
    """Stream ``rec`` through ``reckoner`` in chunks (any chunking gives the same result); None when the
    recording gave no estimate (too short, or nothing usable). With ground truth, the metrics
    (:func:`score_recording`) and, unless ``baselines`` is False, the comparison with the step counter and
    standing still (:func:`baseline_comparison`)."""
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
    result_metrics, comparison, steps = None, None, None
    if rec.has_gt:
        origin = metrics.interpolate_positions(rec.gt_t, rec.gt_xy, t_est[:1])[0]
        pos = pos + origin
        result_metrics = score_recording(t_est, pos, rec)
        if baselines:
            comparison, steps = baseline_comparison(t_est, pos, rec, step_length_model=step_length_model,
                                                    window_s=window_s)
    return ReplayResult(t_est=t_est, pos=pos, elapsed_s=elapsed, duration_s=rec.duration, stats=reckoner.stats,
                        origin=origin, metrics=result_metrics, gt_kind=rec.gt_kind, baselines=comparison,
                        pdr=steps)
