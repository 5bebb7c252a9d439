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
  :attr:`Recording.malformed_rows`.  UTF-8 with or without a byte-order mark,
  LF or CRLF; read in blocks, so memory does not grow with the text.

A non-finite value follows one rule in both formats: the sample is dropped and
counted (by the RoNIN reader for ``.hdf5``, by the reckoner for CSV), and a
recording is refused only when too little is left.  Timestamps must be seconds;
milliseconds, microseconds or nanoseconds are recognised and named.

Output: CSV ``t,x,y``.
"""

from __future__ import annotations

import csv
import itertools
import os
from pathlib import Path
from typing import Iterator, List, Tuple

import numpy as np

from . import android, ronin, timebase
from .recording import Recording, RecordingError

CSV_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az", "qw", "qx", "qy", "qz")
CSV_GT_COLUMNS = ("gt_x", "gt_y")
CSV_BLOCK_ROWS = 65536  # rows parsed at a time: a few MB of text whatever the file's length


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
        dropped_nonfinite=seq.dropped_nonfinite,
    )
    if seq.has_gt:
        rec.gt_t = np.asarray(seq.ts, np.float64)
        rec.gt_xy = np.asarray(seq.gt_pos, np.float64)[:, :2].copy()
    return rec


def _parse_float(s: str) -> float:
    try:
        return float(s)
    except ValueError:
        return float("nan")


def _parse_block(lines: List[str], ncol: int, cols: List[int]) -> Tuple[np.ndarray, int]:
    """The selected columns of a block of CSV body lines ``(rows, len(cols))`` and the malformed-row count.

    A clean numeric block goes through numpy's parser; a block with a bad field or row goes field by
    field (non-numeric or empty fields become NaN, rows with a wrong field count are skipped).
    """
    try:
        data = np.loadtxt(lines, delimiter=",", ndmin=2, dtype=np.float64)
        if data.shape[1] == ncol:
            return data[:, cols], 0
    except ValueError:
        pass
    rows, malformed = [], 0
    for rec in csv.reader(lines):
        if not rec or (len(rec) == 1 and not rec[0].strip()):
            continue
        if len(rec) != ncol:
            malformed += 1
            continue
        rows.append([_parse_float(rec[i]) for i in cols])
    return np.array(rows, np.float64).reshape(-1, len(cols)), malformed


def iter_csv_blocks(path, block_rows: int = CSV_BLOCK_ROWS) -> Iterator[Tuple[Tuple[str, ...], np.ndarray, int]]:
    """Stream a recording CSV: yields ``(columns, block, malformed)`` per ``block_rows`` body lines.

    ``columns`` are the names of ``block``'s columns (:data:`CSV_COLUMNS`, then :data:`CSV_GT_COLUMNS` when
    the header has both); memory stays at one block whatever the file's length. The file is read as UTF-8
    with or without a byte-order mark; CRLF and LF line ends alike. Raises :class:`RecordingError`.
    """
    p = Path(path)
    try:
        f = open(p, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise RecordingError(f"{p}: cannot open ({exc.strerror or exc})") from None
    with f:
        try:
            header_line = f.readline()
            header = [h.strip().lstrip("#").strip() for h in next(csv.reader([header_line]), [])]
            missing = [c for c in CSV_COLUMNS if c not in header]
            if missing:
                raise RecordingError(
                    f"{p}: CSV header must contain {','.join(CSV_COLUMNS)} (missing {','.join(missing)})")
            names = CSV_COLUMNS + (CSV_GT_COLUMNS if all(c in header for c in CSV_GT_COLUMNS) else ())
            cols = [header.index(c) for c in names]
            while True:
                lines = list(itertools.islice(f, block_rows))
                if not lines:
                    return
                lines = [ln for ln in lines if ln.strip()]
                if lines:
                    block, malformed = _parse_block(lines, len(header), cols)
                    yield names, block, malformed
        except UnicodeDecodeError:
            raise RecordingError(f"{p}: not a UTF-8 text CSV file") from None
        except csv.Error as exc:
            raise RecordingError(f"{p}: not a readable CSV file ({exc})") from None


def _count_newlines(path: Path) -> int:
    """Newlines in the file, counted in 1 MB reads: an upper bound on its rows (for preallocating)."""
    count = 0
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            count += chunk.count(b"\n")
    return count


class _Fields:
    """The recording's fields (column ranges of the parsed blocks), each an array allocated once and filled
    block by block (grown only if the newline count underestimated the rows, e.g. CR-only line ends), so the
    peak is the fields themselves plus one block."""

    def __init__(self, capacity: int, spans: Tuple[Tuple[int, int], ...]):
        self.spans = spans
        self.arrays = [np.empty((max(capacity, 1), hi - lo)) for lo, hi in spans]
        self.rows = 0

    def append(self, block: np.ndarray) -> None:
        n = block.shape[0]
        if self.rows + n > self.arrays[0].shape[0]:
            size = max(2 * self.arrays[0].shape[0], self.rows + n)
            self.arrays = [np.concatenate([a[:self.rows], np.empty((size - self.rows, a.shape[1]))])
                           for a in self.arrays]
        for a, (lo, hi) in zip(self.arrays, self.spans):
            a[self.rows:self.rows + n] = block[:, lo:hi]
        self.rows += n

    def result(self) -> list:
        """The fields trimmed to the rows read (views: over-allocation is at most the skipped lines)."""
        return [a[:self.rows] for a in self.arrays]


def read_csv_recording(path) -> Recording:
    """Read the CSV format described in the module docstring, block by block (:func:`iter_csv_blocks`).

    Peak memory is the recording's own arrays plus one block, not a copy of the text. Timestamps that are
    not seconds (milliseconds, microseconds, nanoseconds) are refused naming the unit they look like.
    """
    p = Path(path)
    fields, malformed, names = None, 0, CSV_COLUMNS
    for names, block, bad in iter_csv_blocks(p):
        if fields is None:
            spans = ((0, 1), (1, 4), (4, 7), (7, 11)) + (((11, 13),) if len(names) > len(CSV_COLUMNS) else ())
            fields = _Fields(_count_newlines(p), spans)
        fields.append(block)
        malformed += bad
    if fields is None or fields.rows == 0:
        raise RecordingError(f"{p}: no data rows")
    t, gyro, accel, game_rv, *gt = fields.result()
    t = t[:, 0]
    gt = gt[0] if gt else None
    del fields
    problem = timebase.time_unit_problem(t)
    if problem:
        raise RecordingError(f"{p}: column t: {problem}")
    rec = Recording(name=p.stem, path=p, kind="csv", t=t, gyro=gyro, accel=accel, game_rv=game_rv,
                    malformed_rows=malformed)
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
