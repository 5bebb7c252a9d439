"""Sparse ground truth from a file, for any recording: a CSV of waypoints ``t,x,y``.

``t`` in seconds on the recording's own clock (the times its IMU samples carry), ``x, y`` in metres in any
map frame (the metrics align the estimate onto it). A header line naming the columns ``t``, ``x``, ``y`` (any
order, other columns ignored) is required; ``#`` comment lines and blank lines are skipped. Every problem is
one line naming the file and what is wrong (:class:`~tinyio_runtime.recording.RecordingError`).

Only the standard library and numpy.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import Tuple

import numpy as np

from .recording import Recording, RecordingError

COLUMNS = ("t", "x", "y")


def read_waypoints(path) -> Tuple[np.ndarray, np.ndarray]:
    """``(t (W,), xy (W, 2))`` from a waypoint CSV (the module docstring), sorted by time. Raises
    :class:`RecordingError` for a missing or unreadable file, a header without ``t,x,y``, a non-numeric
    or non-finite value (naming its line), a repeated time, or fewer than two waypoints."""
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{p}: no such waypoint file" if not p.exists() else f"{p}: not a file")
    try:
        with open(p, newline="", encoding="utf-8-sig") as f:
            lines = [(n, line) for n, line in enumerate(f, start=1)
                     if line.strip() and not line.lstrip().startswith("#")]
    except UnicodeDecodeError:
        raise RecordingError(f"{p}: not a UTF-8 text file (waypoints are a CSV t,x,y)") from None
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if not lines:
        raise RecordingError(f"{p}: empty waypoint file (expected a CSV with header t,x,y)")
    header = [h.strip().lower() for h in next(csv.reader([lines[0][1]]))]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise RecordingError(f"{p}: waypoint CSV header must name t,x,y (has {','.join(header) or 'nothing'}; "
                             f"missing {','.join(missing)})")
    cols = [header.index(c) for c in COLUMNS]
    rows = []
    for n, fields in zip((n for n, _ in lines[1:]), csv.reader(line for _, line in lines[1:])):
        if len(fields) < len(header):
            raise RecordingError(f"{p}: line {n}: {len(fields)} fields, the header has {len(header)}")
        try:
            vals = [float(fields[i]) for i in cols]
        except ValueError:
            raise RecordingError(f"{p}: line {n}: not a number in t,x,y ({', '.join(fields[i] for i in cols)})") \
                from None
        if not all(math.isfinite(v) for v in vals):
            raise RecordingError(f"{p}: line {n}: non-finite value in t,x,y")
        rows.append(vals)
    if len(rows) < 2:
        raise RecordingError(f"{p}: {len(rows)} waypoint(s); need at least 2")
    a = np.array(rows, np.float64)
    a = a[np.argsort(a[:, 0], kind="stable")]
    repeated = np.flatnonzero(np.diff(a[:, 0]) == 0)
    if repeated.size:
        raise RecordingError(f"{p}: waypoint time {a[repeated[0], 0]:g} s appears twice")
    return a[:, 0].copy(), a[:, 1:3].copy()


def with_waypoints(rec: Recording, path) -> Recording:
    """A copy of ``rec`` with the waypoints of ``path`` as its ground truth (``gt_kind="waypoints"``; any ground truth
    of its own is replaced and ``meta["ground_truth"]`` says so). Raises :class:`RecordingError` when the
    file is unusable or fewer than two waypoints fall inside the recording's time span (another clock)."""
    t, xy = read_waypoints(path)
    finite = rec.t[np.isfinite(rec.t)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (math.nan, math.nan)
    inside = int(np.count_nonzero((t >= lo) & (t <= hi)))
    if inside < 2:
        raise RecordingError(f"{path}: {inside} of {t.shape[0]} waypoints inside the recording's time span "
                             f"{lo:.6g} .. {hi:.6g} s (waypoints {t[0]:.6g} .. {t[-1]:.6g} s): t must be on the "
                             f"recording's clock, in seconds")
    meta = dict(rec.meta)
    note = f"waypoints from {path}"
    if rec.has_gt:
        note += f" (replacing the recording's own {rec.gt_kind} ground truth)"
    meta["ground_truth"] = note
    return dataclasses.replace(rec, gt_t=t, gt_xy=xy, gt_kind="waypoints", meta=meta)
