"""Reading IMU recordings for the reckoner and writing trajectories.

Inputs:

* a RoNIN sequence folder, its ``data.hdf5`` or ``info.json`` (read with
  :func:`tinyio_runtime.ronin.load_sequence`; calibrated gyro/accel, game_rv,
  the RoNIN init rotor and the ground-truth positions; needs h5py);
* a CSV file with header ``t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz`` (seconds, rad/s,
  m/s^2 in the device frame, game rotation vector w,x,y,z) and optionally
  ``gt_x,gt_y`` (ground-truth position in the game_rv world frame, metres;
  empty where unknown).  Column order is free, extra columns are ignored.
  Non-numeric or empty fields become NaN (the reckoner then drops and counts
  the sample); rows with a wrong number of fields are skipped and counted in
  :attr:`Recording.malformed_rows`.

Output: CSV ``t,x,y``.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

CSV_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az", "qw", "qx", "qy", "qz")
CSV_GT_COLUMNS = ("gt_x", "gt_y")


class RecordingError(ValueError):
    """An input recording cannot be used (missing, unreadable, wrong format)."""


@dataclass
class Recording:
    """An IMU recording ready for :class:`~tinyio_runtime.reckoner.DeadReckoner`.

    ``t`` (N,) s; ``gyro``, ``accel`` (N,3) device frame; ``game_rv`` (N,4)
    (w,x,y,z); ``rotor`` (4,) or None (identity); ``gt_t`` (G,), ``gt_xy``
    (G,2) ground truth or None; ``gt_kind`` says what the ground truth is:
    ``"dense"`` (a position at every frame: ATE/RTE/PDE) or ``"waypoints"``
    (sparse marked positions in a map frame: :func:`metrics.waypoint_metrics`).
    ``meta``: reader-specific facts worth reporting (Android logs: the
    orientation sensor used, lines per type, ...).
    """

    name: str
    path: Path
    kind: str  # "ronin", "csv" or "android"
    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    game_rv: np.ndarray
    rotor: Optional[np.ndarray] = None
    gt_t: Optional[np.ndarray] = None
    gt_xy: Optional[np.ndarray] = None
    malformed_rows: int = 0
    gt_kind: str = "dense"
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def has_gt(self) -> bool:
        return self.gt_t is not None and self.gt_t.shape[0] >= 2

    @property
    def duration(self) -> float:
        ft = self.t[np.isfinite(self.t)]
        return float(ft.max() - ft.min()) if ft.size else 0.0


def read_recording(path) -> Recording:
    """Read a RoNIN sequence (folder, ``data.hdf5``, ``info.json``), an Android sensor log
    (:mod:`tinyio_runtime.android`; recognised by its first lines, or by a ``.txt``/``.log``/``.gz`` name)
    or a CSV file.

    Raises :class:`RecordingError` with a one-line message if it cannot be used.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file or directory")
    if p.is_dir() or p.suffix.lower() in (".hdf5", ".h5") or p.name == "info.json":
        return read_ronin_recording(p)
    from . import android

    if android.sniff_android_log(p) or (p.suffix.lower() in android.LOG_SUFFIXES and not _sniff_csv(p)):
        return android.read_android_log(p)
    return read_csv_recording(p)


def _sniff_csv(path: Path) -> bool:
    """Does the first line look like this module's CSV header (so a ``.txt`` CSV stays a CSV)?"""
    try:
        with open(path, "rb") as f:
            first = f.readline(4096).decode("utf-8", "replace")
    except OSError:
        return False
    header = {h.strip().lstrip("#").strip() for h in first.split(",")}
    return all(c in header for c in CSV_COLUMNS)


def read_ronin_recording(path) -> Recording:
    """Read a RoNIN sequence via :func:`tinyio_runtime.ronin.load_sequence`."""
    from . import ronin

    try:
        seq = ronin.load_sequence(path)
    except ronin.SequenceFormatError as exc:
        raise RecordingError(str(exc).splitlines()[0]) from None
    except ImportError as exc:
        raise RecordingError(str(exc).splitlines()[0]) from None
    except OSError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    return Recording(
        name=seq.name, path=Path(seq.path), kind="ronin",
        t=np.asarray(seq.ts, np.float64), gyro=np.asarray(seq.gyro, np.float64),
        accel=np.asarray(seq.accel, np.float64), game_rv=np.asarray(seq.game_rv, np.float64),
        rotor=np.asarray(seq.init_rotor, np.float64),
        gt_t=np.asarray(seq.ts, np.float64), gt_xy=np.asarray(seq.gt_pos, np.float64)[:, :2].copy(),
    )


def _parse_float(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return float("nan")


def read_csv_recording(path) -> Recording:
    """Read the CSV format described in the module docstring."""
    p = Path(path)
    try:
        f = open(p, newline="", encoding="utf-8")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot open ({exc.strerror or exc})") from None
    with f:
        try:
            header_line = f.readline()
        except UnicodeDecodeError:
            raise RecordingError(f"{p}: not a text CSV file") from None
        header = [h.strip().lstrip("#").strip() for h in next(csv.reader([header_line]), [])]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise RecordingError(
                f"{p}: CSV header must contain {','.join(CSV_COLUMNS)} (missing {','.join(missing)})")
        ncol = len(header)
        cols = [header.index(c) for c in CSV_COLUMNS]
        has_gt = all(c in header for c in CSV_GT_COLUMNS)
        if has_gt:
            cols += [header.index(c) for c in CSV_GT_COLUMNS]
        malformed = 0
        try:
            body = f.read()
        except UnicodeDecodeError:
            raise RecordingError(f"{p}: not a text CSV file") from None
    data = None
    try:  # fast path: a clean numeric file
        lines = body.splitlines()
        if lines:
            data = np.loadtxt(lines, delimiter=",", ndmin=2, dtype=np.float64)
            if data.shape[1] != ncol:
                data = None
        else:
            data = np.zeros((0, ncol))
    except ValueError:
        data = None
    if data is None:  # slow path: tolerate bad fields and rows
        rows = []
        for rec in csv.reader(body.splitlines()):
            if not rec or (len(rec) == 1 and not rec[0].strip()):
                continue
            if len(rec) != ncol:
                malformed += 1
                continue
            rows.append([_parse_float(rec[i]) for i in cols])
        sel = np.array(rows, np.float64).reshape(-1, len(cols))
    else:
        sel = data[:, cols]
    if sel.shape[0] == 0:
        raise RecordingError(f"{p}: no data rows")
    rec = Recording(
        name=p.stem, path=p, kind="csv",
        t=sel[:, 0].copy(), gyro=sel[:, 1:4].copy(), accel=sel[:, 4:7].copy(), game_rv=sel[:, 7:11].copy(),
        malformed_rows=malformed,
    )
    if has_gt:
        gt = sel[:, 11:13]
        ok = np.isfinite(gt).all(axis=1) & np.isfinite(sel[:, 0])
        if np.count_nonzero(ok) >= 2:
            gt_t = sel[ok, 0]
            order = np.argsort(gt_t, kind="stable")
            rec.gt_t = gt_t[order]
            rec.gt_xy = gt[ok][order].copy()
    return rec


def write_recording_csv(path, t, gyro, accel, game_rv, gt_xy=None) -> Path:
    """Write arrays in the reckoner's CSV input format (for tests and conversions)."""
    t = np.asarray(t, np.float64).reshape(-1, 1)
    parts = [t, np.asarray(gyro, np.float64), np.asarray(accel, np.float64), np.asarray(game_rv, np.float64)]
    header = ",".join(CSV_COLUMNS)
    if gt_xy is not None:
        parts.append(np.asarray(gt_xy, np.float64))
        header += "," + ",".join(CSV_GT_COLUMNS)
    np.savetxt(os.fspath(path), np.hstack(parts), delimiter=",", header=header, comments="", fmt="%.17g")
    return Path(path)


def write_trajectory_csv(path, t, pos) -> Path:
    """Write ``t`` (M,) and ``pos`` (M,2) as CSV ``t,x,y`` (full float64 precision)."""
    t = np.asarray(t, np.float64).reshape(-1, 1)
    pos = np.asarray(pos, np.float64).reshape(-1, 2)
    if t.shape[0] != pos.shape[0]:
        raise ValueError("t and pos must have the same length")
    np.savetxt(os.fspath(path), np.hstack([t, pos]), delimiter=",", header="t,x,y", comments="", fmt="%.17g")
    return Path(path)


def read_trajectory_csv(path):
    """Read a ``t,x,y`` CSV back: ``(t (M,), pos (M,2))``."""
    a = np.loadtxt(os.fspath(path), delimiter=",", skiprows=1, ndmin=2)
    return a[:, 0].copy(), a[:, 1:3].copy()
