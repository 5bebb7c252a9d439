"""Reading IMU recordings for the reckoner and writing trajectories.

Inputs (:func:`read_recording` tells them apart by their content, not only by their names):

* a RoNIN sequence folder, its ``data.hdf5`` or ``info.json`` (read with
  :func:`tinyio_runtime.ronin.load_sequence`; calibrated gyro/accel, game_rv,
  the RoNIN init rotor and the ground-truth positions; needs h5py);
* an Android sensor log (:mod:`tinyio_runtime.android`; Indoor Location Competition text, plain or gzip);
* a Sensor Logger export (:mod:`tinyio_runtime.sensorlogger`; zip or folder, iOS or Android);
* a phyphox export (:mod:`tinyio_runtime.phyphox`; zip, folder or one CSV);
* a CSV file with header ``t,gx,gy,gz,ax,ay,az[,qw,qx,qy,qz][,gt_x,gt_y]``, plain or
  gzip-compressed (``.csv.gz``, told by its magic bytes): seconds, rad/s, m/s^2 in the device frame,
  the game rotation vector w,x,y,z (device -> world, z up; without those columns the recording has no
  orientation and the 6-axis filter gives one) and optionally ground truth (metres, empty where
  unknown).  Column order is free, extra columns are ignored.  Non-numeric or empty fields become NaN
  (the reckoner then drops and counts the sample); rows with a wrong number of fields are skipped and
  counted in :attr:`Recording.malformed_rows`.  UTF-8 with or without a byte-order mark, LF or CRLF;
  read in blocks (:mod:`tinyio_runtime.tables`), so memory does not grow with the text.
  iOS CoreMotion conventions are recognised from the samples (:mod:`tinyio_runtime.conventions`): an
  accelerometer of magnitude ~1 is in g, and one whose rotated world z is -g has iOS's sign; both are
  converted to Android's (``meta["accel_converted"]`` says so).

A non-finite value follows one rule in every format: the sample is dropped and counted (by the RoNIN
reader for ``.hdf5``, by the reckoner for CSV), and a recording is refused only when too little is left.
Timestamps must be seconds; milliseconds, microseconds or nanoseconds are recognised and named, and so are
time stamps written with too few digits (most samples repeating the time before them).

Every reader's recording goes through :func:`tinyio_runtime.orientation.resolve_orientation` last, so
``game_rv`` is filled (the phone's own orientation, or the 6-axis filter's when it has none).

Output: CSV ``t,x,y``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional

import numpy as np

from . import android, conventions, phyphox, ronin, sensorlogger, tables, timebase
from . import orientation as _orientation  # the parameter of read_recording is called orientation
from .recording import Recording, RecordingError

CSV_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az", "qw", "qx", "qy", "qz")
CSV_IMU_COLUMNS = CSV_COLUMNS[:7]
CSV_QUAT_COLUMNS = CSV_COLUMNS[7:]
CSV_GT_COLUMNS = ("gt_x", "gt_y")
CSV_BLOCK_ROWS = 65536  # rows parsed at a time: a few MB of text whatever the file's length


def read_recording(path, orientation: str = "auto") -> Recording:
    """Read any recording the runtime knows (module docstring), told apart by its content; then fill its
    orientation (``orientation``: one of :data:`tinyio_runtime.orientation.ORIENTATION_MODES`; see
    :func:`tinyio_runtime.orientation.resolve_orientation`).

    Raises :class:`RecordingError` with a one-line message if it cannot be used.
    """
    return _orientation.resolve_orientation(read_raw_recording(path), orientation)


def read_raw_recording(path) -> Recording:
    """The recording as its reader gives it (``game_rv`` None when it has no orientation sensor); see
    :func:`read_recording`. Raises :class:`RecordingError`."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file or directory")
    if p.is_dir():
        if (p / ronin.DATA_FILE).exists() or (p / ronin.INFO_FILE).exists():
            return read_ronin_recording(p)
        files = tables.FileSet.of(p)
        rec = _read_export(p, files)
        if rec is None:
            raise RecordingError(f"{p}: a folder that is no recording: no RoNIN {ronin.DATA_FILE}, no Sensor Logger "
                                 f"CSVs (time,seconds_elapsed columns), no phyphox CSVs ('Time (s)' columns) "
                                 f"(it holds {_listing(files)})")
        return rec
    if p.suffix.lower() in (".hdf5", ".h5") or p.name == "info.json":
        return read_ronin_recording(p)
    if tables.is_zip(p):
        files = tables.FileSet.of(p)
        rec = _read_export(p, files)
        if rec is None:
            raise RecordingError(f"{p}: a zip archive that is neither a Sensor Logger nor a phyphox export "
                                 f"(it holds {_listing(files)})")
        return rec
    if android.sniff_android_log(p):
        return android.read_android_log(p)
    first = _first_line(p)
    if _is_csv_header(first):
        return read_csv_recording(p)
    single = tables.FileSet(p.parent, {p.name: tables.Source(p)})
    rec = _read_export(p, single)
    if rec is not None:
        return rec
    if p.suffix.lower() in android.LOG_SUFFIXES and not p.name.lower().endswith(".csv.gz"):
        return android.read_android_log(p)  # names why it is not a log
    return read_csv_recording(p)  # names the columns the header lacks


def _read_export(path: Path, files: tables.FileSet) -> Optional[Recording]:
    """A Sensor Logger or phyphox export's recording, or None when ``files`` are neither."""
    if sensorlogger.is_sensor_logger(files):
        return sensorlogger.read_sensor_logger(path, files)
    if phyphox.is_phyphox(files):
        return phyphox.read_phyphox(path, files)
    return None


def _listing(files: tables.FileSet, most: int = 8) -> str:
    names = list(files.files)
    return (", ".join(names[:most]) + (f", ... ({len(names)} files)" if len(names) > most else "")) or "no files"


def _first_line(path: Path) -> str:
    head = tables.Source(path).head(4096)
    return head.split(b"\n", 1)[0].decode("utf-8", "replace").lstrip("\ufeff")


def _is_csv_header(line: str) -> bool:
    """Does ``line`` look like this module's CSV header (so a ``.txt`` or ``.gz`` CSV stays a CSV)?"""
    names, _ = tables.split_header(line, ",")
    return all(c in names for c in CSV_IMU_COLUMNS)


def read_ronin_recording(path) -> Recording:
    """Read a RoNIN sequence via :func:`tinyio_runtime.ronin.load_sequence`.

    IMU-only sequences (no ``pose`` group) are read too: no ground truth, identity rotor. Frames with a
    non-finite value are dropped by the reader and counted in :attr:`Recording.dropped_nonfinite`.
    """

    try:
        seq = ronin.load_sequence(path, require_gt=False)
    except ronin.SequenceFormatError as exc:
        raise RecordingError(str(exc).splitlines()[0]) from None
    except ImportError as exc:
        raise RecordingError(str(exc).splitlines()[0]) from None
    except OSError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    rec = Recording(
        name=seq.name, path=Path(seq.path), kind="ronin",
        t=np.asarray(seq.ts, np.float64), gyro=np.asarray(seq.gyro, np.float64),
        accel=np.asarray(seq.accel, np.float64), game_rv=np.asarray(seq.game_rv, np.float64),
        rotor=np.asarray(seq.init_rotor, np.float64) if seq.has_gt else None,
        dropped_nonfinite=seq.dropped_nonfinite, meta={"orientation": "RoNIN game_rv"},
    )
    if seq.has_gt:
        rec.gt_t = np.asarray(seq.ts, np.float64)
        rec.gt_xy = np.asarray(seq.gt_pos, np.float64)[:, :2].copy()
    return rec


def _csv_columns(path: Path, header: List[str]) -> List[int]:
    """The indices of the CSV's columns: t, gyro, accel, then the quaternion and the ground truth when the
    header has all of their columns. Raises RecordingError naming what is missing."""
    missing = [c for c in CSV_IMU_COLUMNS if c not in header]
    if missing:
        raise RecordingError(f"{path}: CSV header must contain {','.join(CSV_IMU_COLUMNS)} "
                             f"[,{','.join(CSV_QUAT_COLUMNS)}] (missing {','.join(missing)})")
    quat = [c for c in CSV_QUAT_COLUMNS if c in header]
    if quat and len(quat) < len(CSV_QUAT_COLUMNS):
        lacking = [c for c in CSV_QUAT_COLUMNS if c not in header]
        raise RecordingError(f"{path}: CSV header has {','.join(quat)} but not {','.join(lacking)}: give all of "
                             f"{','.join(CSV_QUAT_COLUMNS)} or none (no orientation)")
    names = list(CSV_IMU_COLUMNS) + quat + (list(CSV_GT_COLUMNS) if all(c in header for c in CSV_GT_COLUMNS)
                                            else [])
    return [header.index(c) for c in names]


def read_csv_recording(path) -> Recording:
    """Read the CSV format described in the module docstring (plain or gzip), block by block.

    Peak memory is the recording's own arrays plus one block, not a copy of the text. Timestamps that are
    not seconds (milliseconds, microseconds, nanoseconds) or that look quantised are refused naming why.
    An accelerometer in g or with iOS's sign is converted to Android's convention, named in ``meta``.
    """
    p = Path(path)
    source = tables.Source(p)
    layout = {}

    def select(header: List[str]) -> List[int]:
        cols = _csv_columns(p, header)
        layout["quat"] = len(cols) >= 11
        layout["gt"] = len(cols) in (9, 13)
        return cols

    def spans(n_cols: int):
        out = [(0, 1), (1, 4), (4, 7)]
        if layout["quat"]:
            out.append((7, 11))
        if layout["gt"]:
            out.append((n_cols - 2, n_cols))
        return out

    header, delimiter = tables.read_header(source, ",")
    n_cols = len(select(header))
    table = tables.read_table(source, select, spans(n_cols), delimiter=delimiter, block_rows=CSV_BLOCK_ROWS)
    if table.rows == 0:
        raise RecordingError(f"{p}: no data rows")
    fields = table.fields
    t, gyro, accel = fields[0][:, 0], fields[1], fields[2]
    game_rv = fields[3] if layout["quat"] else None
    gt = fields[-1] if layout["gt"] else None
    problem = timebase.time_problem(t)
    if problem:
        raise RecordingError(f"{p}: column t: {problem}")
    convention = conventions.accel_convention(accel, game_rv)
    if convention.factor != 1.0:
        accel *= convention.factor
    meta = {"orientation": "CSV qw,qx,qy,qz" if game_rv is not None else None,
            "accel_convention": convention.as_meta()}
    if convention.note:
        meta["accel_converted"] = convention.note
    rec = Recording(name=_csv_name(p), path=p, kind="csv", t=t, gyro=gyro, accel=accel, game_rv=game_rv,
                    malformed_rows=table.malformed, meta=meta)
    if gt is not None:
        ok = np.isfinite(gt).all(axis=1) & np.isfinite(t)
        if np.count_nonzero(ok) >= 2:
            # the usual case (ground truth on every row, times in order) shares the arrays instead of copying
            gt_t, gt_xy = (t, gt) if ok.all() else (t[ok], gt[ok])
            if not np.all(gt_t[1:] >= gt_t[:-1]):
                order = np.argsort(gt_t, kind="stable")
                gt_t, gt_xy = gt_t[order], gt_xy[order]
            rec.gt_t, rec.gt_xy = gt_t, gt_xy
    return rec


def _csv_name(path: Path) -> str:
    name = path.name
    for suffix in (".gz", ".csv", ".txt"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
    return name


def write_recording_csv(path, t, gyro, accel, game_rv=None, gt_xy=None) -> Path:
    """Write arrays in the reckoner's CSV input format (for tests and conversions); ``game_rv=None`` writes
    no orientation columns."""
    t = np.asarray(t, np.float64).reshape(-1, 1)
    parts = [t, np.asarray(gyro, np.float64), np.asarray(accel, np.float64)]
    names = list(CSV_IMU_COLUMNS)
    if game_rv is not None:
        parts.append(np.asarray(game_rv, np.float64))
        names += CSV_QUAT_COLUMNS
    if gt_xy is not None:
        parts.append(np.asarray(gt_xy, np.float64))
        names += CSV_GT_COLUMNS
    np.savetxt(os.fspath(path), np.hstack(parts), delimiter=",", header=",".join(names), comments="", fmt="%.17g")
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
