"""Training windows from waypoint-supervised phone recordings (raw Android logs with sparse ground truth).

A walk has IMU data on the phone's clocks and a few ground-truth waypoints (one every ~5 s) in the floor
map's frame. Training needs a velocity per window in the frame the model reads its input in (the
orientation sensor's world frame), so three things are TinyIO's own here:

* **The map <-> orientation-frame yaw offset.** The map frame is not east-north-up, and indoor magnetic
  fields bend the rotation vector's yaw locally (a game rotation vector has an arbitrary yaw per walk).
  Per walk segment (consecutive waypoints at least ``MIN_SEGMENT_M`` apart) the offset is the angle between
  the waypoint displacement and the phone's mean forward axis (device +y) over that segment: survey walks
  are made with the phone held in front, pointing where the walker goes. A walk's offset is the
  length-weighted circular mean of its segments; walks of one floor map share one offset (the floor's
  :func:`floor_offset`, the value most of its walks agree on), and a walk keeps its own only when its
  segments agree (resultant length >= ``MIN_CONCENTRATION``) and it lies within ``MAX_WALK_DEVIATION_DEG``
  of its floor's. That tolerates local magnetic bends, and a walk with the phone held otherwise (landscape)
  takes the floor's offset instead of turning its labels around.
* **Targets between waypoints.** The walker is taken to move on the straight line between consecutive
  waypoints at constant speed (how the surveyors walked); a window's target is the displacement of that
  path over the window's span divided by its duration, i.e. the RoNIN target ``(p(t+w) - p(t)) / w`` on the
  waypoint polyline. Only windows inside the first and last waypoint are used.
* **The same input as the phone.** Features come from the runtime's own :func:`grid_segments` (the
  reckoner's validation, resampling to the model's rate and frame rotation), so training sees exactly
  what the streaming reckoner feeds the model, whatever the phone's sample rate.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tinyio_runtime.frames import quat_rotate
from tinyio_runtime.io import Recording, RecordingError, read_recording
from tinyio_runtime.reckoner import grid_segments

from .windows import WindowSet

MIN_SEGMENT_M = 2.0  # shorter waypoint segments say little about direction
MIN_CONCENTRATION = 0.8  # resultant length of a walk's segment offsets to trust its own offset
MAX_WALK_DEVIATION_DEG = 30.0  # a walk's own offset is kept only this close to its floor's
MIN_WAYPOINTS = 2


@dataclass
class WaypointWalk:
    """One walk on the model's grid: ``segments`` of ``(t (n,), features (n, 6))``, waypoints in map frame."""

    name: str
    group: str  # walks of one group share a map frame (the floor's folder)
    segments: list[tuple[np.ndarray, np.ndarray]]
    wp_t: np.ndarray  # (K,) s, same clock as the segments' t
    wp_xy: np.ndarray  # (K, 2) m, map frame
    forward_offset: tuple[float, float]  # (circular mean offset rad, weight: segment metres * concentration)
    concentration: float


def _forward_offsets(rec: Recording) -> tuple[float, float, float]:
    """(offset rad, metres used, concentration) of map heading minus the phone's forward heading."""
    forward = quat_rotate(rec.game_rv, np.tile([0.0, 1.0, 0.0], (len(rec.t), 1)))[:, :2]
    angles, weights = [], []
    for i in range(len(rec.gt_t) - 1):
        d = rec.gt_xy[i + 1] - rec.gt_xy[i]
        inside = (rec.t >= rec.gt_t[i]) & (rec.t < rec.gt_t[i + 1])
        length = float(np.hypot(*d))
        if length < MIN_SEGMENT_M or np.count_nonzero(inside) < 10:
            continue
        h = forward[inside].mean(axis=0)
        if not np.hypot(*h) > 0.3:  # phone flat-ish pointing up or down: no heading to compare
            continue
        angles.append(np.arctan2(d[1], d[0]) - np.arctan2(h[1], h[0]))
        weights.append(length)
    if not weights:
        return 0.0, 0.0, 0.0
    z = np.sum(np.asarray(weights) * np.exp(1j * np.asarray(angles)))
    total = float(np.sum(weights))
    return float(np.angle(z)), total, float(abs(z) / total)


def load_walk(path: str | os.PathLike, rate_hz: float = 200.0, group: str | None = None) -> WaypointWalk:
    """Read one waypoint-annotated recording onto the model's grid (raises RecordingError if unusable)."""
    rec = read_recording(path)
    if rec.gt_t is None or len(rec.gt_t) < MIN_WAYPOINTS or rec.gt_kind != "waypoints":
        raise RecordingError(f"{path}: needs at least {MIN_WAYPOINTS} waypoints for waypoint training")
    offset, metres, conc = _forward_offsets(rec)
    segments = list(grid_segments(rec.t, rec.gyro, rec.accel, rec.game_rv, rate_hz, rotor=rec.rotor))
    return WaypointWalk(name=rec.name, group=group if group is not None else Path(path).parent.name,
                        segments=segments, wp_t=np.asarray(rec.gt_t, np.float64),
                        wp_xy=np.asarray(rec.gt_xy, np.float64), forward_offset=(offset, metres * conc),
                        concentration=conc)


def _circular_distance(a: np.ndarray, b: float) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - b))))


def floor_offset(offsets: np.ndarray, weights: np.ndarray) -> float:
    """The offset most walks agree on: the candidate with the most weight within ``MAX_WALK_DEVIATION_DEG``,
    refined as its inliers' weighted circular mean. A mode, not a mean: a phone held in landscape or a
    walk under a magnetic bend is an outlier, not a pull on the floor's value."""
    tol = np.radians(MAX_WALK_DEVIATION_DEG)
    support = [float(np.sum(weights[_circular_distance(offsets, c) <= tol])) for c in offsets]
    best = offsets[int(np.argmax(support))]
    inliers = _circular_distance(offsets, best) <= tol
    return float(np.angle(np.sum(weights[inliers] * np.exp(1j * offsets[inliers]))))


def yaw_offsets(walks: list[WaypointWalk]) -> dict[str, float]:
    """Per walk name, the map-from-orientation-frame yaw (rad) used for its labels (see module docstring)."""
    floors = {}
    for group in {w.group for w in walks}:
        members = [w for w in walks if w.group == group and w.forward_offset[1] > 0]
        floors[group] = floor_offset(np.array([w.forward_offset[0] for w in members]),
                                     np.array([w.forward_offset[1] for w in members])) if members else 0.0
    out = {}
    for w in walks:
        own, floor = w.forward_offset[0], floors[w.group]
        deviation = float(_circular_distance(own, floor))
        keep_own = w.concentration >= MIN_CONCENTRATION and np.degrees(deviation) <= MAX_WALK_DEVIATION_DEG
        out[w.name] = own if keep_own else floor
    return out


def polyline_targets(t: np.ndarray, wp_t: np.ndarray, wp_xy: np.ndarray, window: int, rate_hz: float) -> np.ndarray:
    """``(n - window, 2)`` velocity targets of windows starting at ``t[:n - window]``; NaN outside the waypoints."""
    n = len(t)
    if n <= window:
        return np.zeros((0, 2))
    t0 = t[: n - window]
    t1 = t0 + window / rate_hz
    p0 = np.stack([np.interp(t0, wp_t, wp_xy[:, k]) for k in range(2)], axis=1)
    p1 = np.stack([np.interp(t1, wp_t, wp_xy[:, k]) for k in range(2)], axis=1)
    v = (p1 - p0) / (t1 - t0)[:, None]
    v[(t0 < wp_t[0]) | (t1 > wp_t[-1])] = np.nan
    return v


def waypoint_window_set(walks: list[WaypointWalk], window: int = 200, step: int = 10,
                        rate_hz: float = 200.0) -> WindowSet:
    """Windows every ``step`` grid samples of every segment, labelled from the waypoints (rotated into the
    orientation frame by :func:`yaw_offsets`); windows outside the waypoints are left out."""
    offsets = yaw_offsets(walks)
    features, targets, index, names = [], [], [], []
    for w in walks:
        c, s = np.cos(-offsets[w.name]), np.sin(-offsets[w.name])
        wp = w.wp_xy @ np.array([[c, s], [-s, c]])  # map -> orientation frame: rotate by -offset
        for t, F in w.segments:
            v = polyline_targets(t, w.wp_t, wp, window, rate_hz)
            starts = np.arange(0, len(v), step)
            starts = starts[np.isfinite(v[starts]).all(axis=1)] if len(starts) else starts
            if not len(starts):
                continue
            k = len(features)
            features.append(F.astype(np.float32))
            targets.append(np.nan_to_num(v).astype(np.float32))
            index.append(np.stack([np.full(len(starts), k), starts], axis=1))
            names.append(w.name)
    idx = np.concatenate(index).astype(np.int64) if index else np.zeros((0, 2), np.int64)
    return WindowSet(features, targets, idx, window, names)
