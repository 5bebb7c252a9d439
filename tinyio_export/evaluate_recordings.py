"""Evaluation on recordings the runtime reads (Android sensor logs with waypoints, CSV, RoNIN), one walk at a time.

Every walk goes through the runtime's own input path, :func:`tinyio_runtime.reckoner.model_windows` (validated,
resampled onto the model's grid, rotated into its frame: what `DeadReckoner` streams on a phone), for a torch
checkpoint and an ONNX file alike; velocities are integrated in the streaming convention and the trajectory
starts at the ground truth's position. Waypoint ground truth is scored with
:func:`tinyio_runtime.metrics.waypoint_metrics`, dense ground truth with ATE/RTE/PDE.

A walk that cannot be read is skipped with its reason (the caller exits 1); a walk that gives no estimate or
covers fewer than two waypoints is listed as not scored.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from tinyio_runtime.io import RecordingError, read_recording
from tinyio_runtime.metrics import interpolate_positions, stream_trajectory, waypoint_metrics
from tinyio_runtime.reckoner import model_windows
from tinyio_runtime.replay import score

from .console import table
from .evaluate import Predictor

WAYPOINT_KEYS = ("path_length_ratio", "path_length_ratio_full", "waypoint_error", "zero_velocity_error",
                 "error_ratio")
DENSE_KEYS = ("ate", "rte", "pde")


def evaluate_recording(predict: Predictor, rec, window: int, step: int, rate_hz: float) -> dict[str, Any]:
    """One walk: ``{"walk", "path", "seconds", "gt_kind", "estimates", "metrics" (or None), "note"}``."""
    row: dict[str, Any] = {"walk": rec.name, "path": str(rec.path), "seconds": round(rec.duration, 3),
                           "gt_kind": rec.gt_kind if rec.has_gt else None, "malformed_rows": rec.malformed_rows,
                           "metrics": None, "note": None}
    X, t_end = model_windows(rec, window, step, rate_hz)
    velocities = np.asarray(predict(X), dtype=np.float64).reshape(-1, 2) if X.shape[0] else np.zeros((0, 2))
    ok = np.isfinite(velocities).all(axis=1)  # the reckoner does not integrate non-finite outputs either
    velocities, t_end = velocities[ok], t_end[ok]
    row["estimates"] = int(t_end.shape[0])
    if t_end.shape[0] == 0:
        row["note"] = f"no estimate: no {window / rate_hz:g} s stretch of usable samples"
        return row
    dt = step / rate_hz
    t_est = np.concatenate([[t_end[0] - dt], t_end])
    origin = interpolate_positions(rec.gt_t, rec.gt_xy, t_est[:1])[0] if rec.has_gt else np.zeros(2)
    pos = stream_trajectory(velocities, dt, origin)
    if not rec.has_gt:
        row["note"] = "no ground truth"
    elif rec.gt_kind == "waypoints":
        try:
            row["metrics"] = waypoint_metrics(t_est, pos, rec.gt_t, rec.gt_xy)
        except ValueError as exc:
            row["note"] = str(exc)
    else:
        row["metrics"] = score(t_est, pos, rec.gt_t, rec.gt_xy, 12000 if rec.kind == "ronin" else None)
        if row["metrics"] is None:
            row["note"] = "ground truth does not overlap the estimate"
    return row


def _medians(rows: Sequence[dict], keys: Iterable[str]) -> dict[str, float]:
    out = {}
    for k in keys:
        vals = [r["metrics"][k] for r in rows if np.isfinite(r["metrics"].get(k, np.nan))]
        out[k] = float(np.median(vals)) if vals else float("nan")
    return out


def evaluate_recordings(predict: Predictor, paths: Sequence[Path], window: int, step: int, rate_hz: float, *,
                        progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every walk in ``paths``; returns per-walk rows, the waypoint and dense medians, the walks better than
    zero velocity (``error_ratio < 1``), and the walks skipped (unreadable: ``{"path", "reason"}``)."""
    rows, skipped = [], []
    start = time.perf_counter()
    for path in paths:
        try:
            rec = read_recording(path)
        except RecordingError as exc:
            skipped.append({"path": str(path), "reason": str(exc)})
        else:
            rows.append(evaluate_recording(predict, rec, window, step, rate_hz))
        if progress is not None:
            progress(Path(path).name)
    wp = [r for r in rows if r["metrics"] is not None and r["gt_kind"] == "waypoints"]
    dense = [r for r in rows if r["metrics"] is not None and r["gt_kind"] == "dense"]
    result: dict[str, Any] = {
        "walks": rows, "skipped": skipped, "window": window, "step": step, "sample_rate_hz": rate_hz,
        "scored_waypoints": len(wp), "scored_dense": len(dense),
        "not_scored": [{"walk": r["walk"], "reason": r["note"]} for r in rows if r["metrics"] is None],
        "elapsed_s": time.perf_counter() - start,
    }
    if wp:
        result["waypoint_median"] = _medians(wp, WAYPOINT_KEYS)
        result["better_than_zero_velocity"] = sum(1 for r in wp if r["metrics"]["error_ratio"] < 1.0)
    if dense:
        result["dense_median"] = _medians(dense, DENSE_KEYS)
        result["dense_mean"] = {k: float(np.mean([r["metrics"][k] for r in dense])) for k in DENSE_KEYS}
    return result


def format_recordings_report(result: dict[str, Any]) -> str:
    """The per-walk tables (waypoints, dense) with their medians, then skipped and unscored walks."""
    lines = []
    wp = [r for r in result["walks"] if r["metrics"] is not None and r["gt_kind"] == "waypoints"]
    if wp:
        def cells(m):
            return [f"{m['path_length_ratio']:.2f}", f"{m['path_length_ratio_full']:.2f}",
                    f"{m['waypoint_error']:.2f}", f"{m['zero_velocity_error']:.2f}", f"{m['error_ratio']:.2f}"]
        body = [[r["walk"], f"{r['seconds']:.0f}", r["metrics"]["waypoints"], *cells(r["metrics"])] for r in wp]
        body.append(["median", "", "", *cells(result["waypoint_median"])])
        lines.append(table(["walk", "s", "waypoints", "path ratio", "(full)", "error m", "zero-vel m", "ratio"],
                           body))
        lines.append(f"\n{len(wp)} walks with waypoints: better than zero velocity on "
                     f"{result['better_than_zero_velocity']} of {len(wp)}; medians: path length ratio "
                     f"{result['waypoint_median']['path_length_ratio']:.3f}, waypoint error "
                     f"{result['waypoint_median']['waypoint_error']:.2f} m, ratio to zero velocity "
                     f"{result['waypoint_median']['error_ratio']:.3f}")
    dense = [r for r in result["walks"] if r["metrics"] is not None and r["gt_kind"] == "dense"]
    if dense:
        body = [[r["walk"], f"{r['seconds']:.0f}", *(f"{r['metrics'][k]:.3f}" for k in DENSE_KEYS)] for r in dense]
        body.append(["median", "", *(f"{result['dense_median'][k]:.3f}" for k in DENSE_KEYS)])
        lines.append(("\n" if lines else "") + table(["walk", "s", "ATE", "RTE", "PDE"], body))
    bad = [r for r in result["walks"] if r["malformed_rows"]]
    if bad:
        listed = ", ".join(f"{r['walk']} {r['malformed_rows']}" for r in bad[:5]) + (" ..." if len(bad) > 5 else "")
        lines.append(f"malformed lines skipped: {sum(r['malformed_rows'] for r in bad)} in {len(bad)} walks "
                     f"({listed})")
    for r in result["not_scored"]:
        lines.append(f"not scored  {r['walk']}: {r['reason']}")
    for s in result["skipped"]:
        lines.append(f"SKIPPED  {s['reason']}")
    return "\n".join(lines)
