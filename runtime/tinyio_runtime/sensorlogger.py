"""Reading Sensor Logger exports (the app by Kelvin Choi, iOS and Android): a ``.zip`` or a folder of CSVs.

What the app's published documentation says (github.com/tszheichoi/awesome-sensor-logger: README.md
"Understanding Timestamps" and "Accessing Recording Metadata", UNITS.md, COORDINATES.md, CROSSPLATFORM.md,
ORIENTATION.md; read 2025), and what this reader does with it:

* **Files**: one CSV per sensor, ``Accelerometer.csv``, ``Gyroscope.csv``, ``Gravity.csv``,
  ``Orientation.csv``, ``TotalAcceleration.csv`` (Android only), ``AccelerometerUncalibrated.csv``,
  ``GyroscopeUncalibrated.csv``, ``Metadata.csv``, ... Columns ``time,seconds_elapsed,z,y,x`` for the
  three-axis sensors and ``time,seconds_elapsed,qz,qy,qx,qw,roll,pitch,yaw`` for the orientation (read by
  name, in any order).
* **Rows**: a row with a wrong field count is skipped, one with a non-numeric or non-finite value dropped
  (there is nothing to interpolate from); both are counted in :attr:`Recording.malformed_rows`.
* **Clock**: ``time`` is Unix time in **nanoseconds** (UTC), the same clock in every file;
  ``seconds_elapsed`` is seconds since the recording's start (it can be negative: buffered samples). The
  reader uses ``time`` (-> seconds since the epoch), ``seconds_elapsed`` when a file has no ``time``.
* **Units**: ``Accelerometer.csv`` is m/s^2 (g taken as 9.80665) **without gravity** on both platforms
  (on Android the linear-acceleration sensor); ``TotalAcceleration.csv`` (Android only) is the raw
  accelerometer **with gravity**, m/s^2; ``Gravity.csv`` m/s^2; on iOS "you may create acceleration with
  gravity by combining the Accelerometer and Gravity sensor readings". ``AccelerometerUncalibrated.csv`` is
  in **g on iOS** (m/s^2 when "Standardise Units & Frames" is on) and m/s^2 on Android. Gyroscope rad/s on
  both, same sign.
* **Sign**: "iOS and Android differ by a negative sign in all three x, y and z axes" for acceleration and
  gravity (flat on a table, gravity is ``-z`` on iOS, ``+z`` on Android), unless "Standardise Units &
  Frames" (app 1.29+) converted iOS's values to Android's. ``Metadata.csv`` names the ``platform`` (ios,
  android) and whether ``standardisation`` was on.
* **Orientation**: quaternion ``qx, qy, qz, qw`` (and yaw/pitch/roll) in an x-north, z-vertical
  reference frame; on Android from the rotation vector (magnetic north), on iOS CoreMotion's attitude
  (true north). On Android the app can also log a game orientation (no magnetometer).

Gravity-included acceleration in Android's convention (+g up at rest, m/s^2) whatever the platform:
``TotalAcceleration.csv`` when there is one; else ``Accelerometer.csv + Gravity.csv`` (gravity
interpolated onto the accelerometer's times); else ``AccelerometerUncalibrated.csv``. Its sign and units
are then told by :func:`tinyio_runtime.conventions.accel_convention` from the samples and the orientation
(world z of the rotated accelerometer), with the platform of ``Metadata.csv`` when the orientation cannot
tell; the quaternion's direction (device -> world or its inverse) by the gyroscope
(:func:`~tinyio_runtime.conventions.quaternion_direction`). ``meta`` says what was used and converted.

Everything is put on the accelerometer's time stamps, as the Android log reader does (gyroscope
interpolated, orientation slerped, no interpolation across a gap over ``SENSOR_GAP_S``).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import conventions, tables, timebase
from .recording import Recording, RecordingError
from .resample import onto_timeline, sorted_unique, within_spans

SENSOR_GAP_S = 0.5  # no interpolation across a sensor gap longer than this (as for Android logs)
TIME_COLUMNS = ("time", "seconds_elapsed")
XYZ = ("x", "y", "z")
QUAT = ("qw", "qx", "qy", "qz")
TOTAL, USER, GRAVITY, RAW_ACCEL = ("TotalAcceleration.csv", "Accelerometer.csv", "Gravity.csv",
                                   "AccelerometerUncalibrated.csv")
GYRO, RAW_GYRO, ORIENTATION, METADATA = ("Gyroscope.csv", "GyroscopeUncalibrated.csv", "Orientation.csv",
                                         "Metadata.csv")
SENSOR_FILES = (TOTAL, USER, GRAVITY, RAW_ACCEL, GYRO, RAW_GYRO, ORIENTATION)


def _header(source: tables.Source) -> List[str]:
    try:
        names, _ = tables.read_header(source, ",")
    except RecordingError:
        return []
    return [n.lower() for n in names]


def is_sensor_logger(files: tables.FileSet) -> bool:
    """Do ``files`` hold a Sensor Logger export: one of its sensor files with ``time``/``seconds_elapsed``
    columns, or its ``Metadata.csv``?"""
    for name in SENSOR_FILES:
        for source in files.by_basename(name):
            if "seconds_elapsed" in _header(source):
                return True
    return any("device name" in _header(s) for s in files.by_basename(METADATA))


def read_metadata(files: tables.FileSet) -> Dict[str, str]:
    """``Metadata.csv``'s first row, column name -> value (empty when there is none)."""
    for source in files.by_basename(METADATA):
        text = source.head(65536).decode("utf-8", "replace").lstrip("\ufeff")
        rows = list(csv.reader(text.splitlines()))
        if len(rows) >= 2:
            return {k.strip(): v.strip() for k, v in zip(rows[0], rows[1])}
    return {}


class _Stream:
    """One sensor file's samples: times (s, sorted, distinct), values, and what reading them counted."""

    def __init__(self, name: str, t: np.ndarray, values: np.ndarray, malformed: int, duplicates: int, clock: str):
        self.name, self.t, self.values = name, t, values
        self.malformed, self.duplicates, self.clock = malformed, duplicates, clock


def _read_stream(source: tables.Source, columns: Tuple[str, ...]) -> _Stream:
    """The file's time (``time`` ns, else ``seconds_elapsed`` s) and ``columns``, sorted and de-duplicated.
    Raises RecordingError naming missing columns, or quantised or implausible time stamps."""
    clock: List[str] = []

    def select(header: List[str]) -> List[int]:
        names = [h.lower() for h in header]
        when = next((c for c in TIME_COLUMNS if c in names), None)
        missing = [c for c in columns if c not in names] + ([] if when else ["time"])
        if missing:
            raise RecordingError(f"{source.name}: a Sensor Logger file needs the columns time (or "
                                 f"seconds_elapsed),{','.join(columns)} (missing {','.join(missing)}; it has "
                                 f"{','.join(header) or 'no header'})")
        clock.append(when)
        return [names.index(when)] + [names.index(c) for c in columns]

    table = tables.read_table(source, select, ((0, 1), (1, 1 + len(columns))), delimiter=",")
    t, values = table.fields[0][:, 0], table.fields[1]
    if clock[0] == "time":
        t = t * 1e-9  # nanoseconds since the epoch
    problem = timebase.time_problem(t)
    if problem:
        raise RecordingError(f"{source.name}: column {clock[0]}: {problem}")
    finite = np.isfinite(values).all(axis=1)  # a non-numeric field: nothing to interpolate from
    malformed = table.malformed + int(np.count_nonzero(~finite))
    t, values, duplicates = sorted_unique(t[finite], values[finite])
    return _Stream(source.basename, t, values, malformed, duplicates,
                   "time (ns since the epoch)" if clock[0] == "time" else "seconds_elapsed (s since the start)")


def _first(files: tables.FileSet, name: str) -> Optional[tables.Source]:
    found = files.by_basename(name)
    return found[0] if found else None


def _game_orientation(files: tables.FileSet) -> Optional[tables.Source]:
    """An extra game orientation file (no magnetometer) when the export has one with quaternion columns."""
    for source in files.files.values():
        base = source.basename.casefold()
        if base.endswith(".csv") and "game" in base and "orientation" in base:
            if all(c in _header(source) for c in QUAT):
                return source
    return None


def _gravity_included(files: tables.FileSet, present: List[str]) -> Tuple[_Stream, str]:
    """The gravity-included accelerometer (file's own sign and units) and which files made it."""
    total, user, gravity, raw = (_first(files, n) for n in (TOTAL, USER, GRAVITY, RAW_ACCEL))
    if total is not None:
        return _read_stream(total, XYZ), TOTAL
    if user is not None and gravity is not None:
        a, g = _read_stream(user, XYZ), _read_stream(gravity, XYZ)
        inside = within_spans(a.t, g.t) if g.t.size >= 2 else np.zeros(a.t.shape[0], bool)
        if np.count_nonzero(inside) >= 2:
            (g_at,), ok = onto_timeline(a.t[inside], [(g.t, g.values, False)], SENSOR_GAP_S)
            keep = np.flatnonzero(inside)[ok]
            a.t, a.values = a.t[keep], a.values[keep] + g_at[ok]
            a.malformed += g.malformed
            a.name = f"{USER} + {GRAVITY}"
            return a, f"{USER} + {GRAVITY}"
    if raw is not None:
        return _read_stream(raw, XYZ), RAW_ACCEL
    raise RecordingError(f"{files.root}: no gravity-included accelerometer: a Sensor Logger export needs "
                         f"{TOTAL}, {USER} with {GRAVITY}, or {RAW_ACCEL} (it has {', '.join(present) or 'none'})")


def _platform(meta: Dict[str, str]) -> Optional[str]:
    """The platform whose sign convention the export's acceleration has: "android" when standardised."""
    platform = meta.get("platform", "").strip().lower()
    if meta.get("standardisation", "").strip().lower() == "true":
        return "android"
    return platform if platform in ("ios", "android") else None


def _recording_name(path: Path) -> str:
    return path.stem if path.suffix.lower() == ".zip" else path.name


def read_sensor_logger(path, files: Optional[tables.FileSet] = None) -> Recording:
    """Read a Sensor Logger export (zip, folder, or ``files`` already listed) into a
    :class:`~tinyio_runtime.recording.Recording` (``kind="sensorlogger"``, times in seconds since the
    epoch). ``game_rv`` is the export's orientation turned device -> world, None when it has none.
    Raises :class:`RecordingError` (one line) naming what is there and what is missing."""
    p = Path(path)
    files = files or tables.FileSet.of(p)
    present = sorted({s.basename for s in files.files.values() if s.basename.lower().endswith(".csv")})
    gyro_source = _first(files, GYRO) or _first(files, RAW_GYRO)
    if gyro_source is None:
        raise RecordingError(f"{p}: no gyroscope: a Sensor Logger export needs {GYRO} or {RAW_GYRO} "
                             f"(it has {', '.join(present) or 'no CSV files'})")
    accel, accel_from = _gravity_included(files, present)
    gyro = _read_stream(gyro_source, XYZ)
    ori_source = _game_orientation(files) or _first(files, ORIENTATION)
    ori = _read_stream(ori_source, QUAT) if ori_source is not None else None
    if ori is not None:
        norm = np.linalg.norm(ori.values, axis=1)
        ori.values = ori.values / np.where(norm > 0, norm, np.nan)[:, None]
        if ori.t.size < 2:
            ori = None
    streams = [gyro] + ([ori] if ori is not None else [])
    for s in [accel] + streams:
        if s.t.size < 2:
            raise RecordingError(f"{p}: {s.name} has {s.t.size} usable samples (at least 2 needed)")
    inside = within_spans(accel.t, *(s.t for s in streams))
    if np.count_nonzero(inside) < 2:
        raise RecordingError(f"{p}: the accelerometer ({accel_from}), {' and '.join(s.name for s in streams)} "
                             f"do not overlap in time")
    t, a = accel.t[inside], accel.values[inside]
    (g, *q), ok = onto_timeline(t, [(s.t, s.values, s is ori) for s in streams], SENSOR_GAP_S)
    t, a, g = t[ok], a[ok], g[ok]
    q = q[0][ok] if q else None
    meta_file = read_metadata(files)
    meta = {"orientation": f"Sensor Logger {ori.name}" if q is not None else None,
            "platform": meta_file.get("platform") or None, "accel_source": accel_from,
            "clock": accel.clock, "files": present,
            "duplicate_timestamps": {s.name: s.duplicates for s in [accel] + streams if s.duplicates},
            "dropped_in_sensor_gaps": int(np.count_nonzero(~ok))}
    if meta_file:
        meta["metadata"] = meta_file
    if q is not None:
        direction = conventions.quaternion_direction(t, q, g)
        meta["quaternion_direction"] = {True: "device -> world", None: "device -> world (not told by the gyro)",
                                        False: "world -> device in the file: conjugated"}[direction]
        if direction is False:
            q = q * np.array([1.0, -1.0, -1.0, -1.0])
    convention = conventions.accel_convention(a, q, _platform(meta_file))
    if convention.factor != 1.0:
        a *= convention.factor
    meta["accel_convention"] = convention.as_meta()
    if convention.note:
        meta["accel_converted"] = convention.note
    return Recording(name=_recording_name(p), path=p, kind="sensorlogger", t=t, gyro=g, accel=a, game_rv=q,
                     malformed_rows=sum(s.malformed for s in [accel] + streams), meta=meta)
