"""Reading phyphox exports (RWTH Aachen's phyphox app, iOS and Android): a ``.zip`` or folder of CSVs, or
one CSV.

What phyphox's own code writes (github.com/phyphox: phyphox-android ``SimpleExperimentCreator.java`` and
``ExperimentTimeReference.java``, phyphox-ios ``ExperimentExport.swift``, ``ExperimentExportSet.swift``
and ``ExperimentSensorInput.swift``; read 2025), and what this reader does with it:

* **Files**: one CSV per export set, named after the set: an experiment made in the app with several
  sensors writes ``Accelerometer.csv`` (columns ``"Time (s)"``, ``"Acceleration x (m/s^2)"``, y, z),
  ``Gyroscope.csv`` (``"Gyroscope x (rad/s)"``, ...), ``Linear Acceleration.csv`` (``"Linear
  Acceleration x (m/s^2)"``, ...), ``Gravity.csv`` (``"Acceleration x (m/s^2)"``, ...: named by its file)
  and ``Orientation.csv``; the built-in single-sensor experiments write ``Raw Data.csv``. A zip also holds
  ``meta/device.csv`` (property, value) and ``meta/time.csv`` (event, experiment time, system time).
* **Text**: header names in quotes; numbers with 10 significant digits (``1.234567890E-2``), ``NaN``
  where a shorter column has no value; delimiter comma, tab or semicolon and decimal point or decimal
  comma, as the user chose ("CSV (Semicolon, decimal comma)", ...).
* **Units and sign**: acceleration in m/s^2 **with gravity** ("Acceleration with g") or without it
  ("Linear Acceleration"), gyroscope rad/s, both in **Android's convention on both platforms**: on iOS
  phyphox multiplies CoreMotion's g by -9.81 itself. The reader still checks the units
  (:func:`tinyio_runtime.conventions.accel_convention`).
* **Clock**: ``Time (s)`` is *experiment time*: seconds since the start, with paused intervals left out
  (a resumed measurement continues where it paused). ``meta/time.csv`` maps each START to the system time
  (Unix seconds); the reader puts every sample on that clock, so a pause shows as the gap it was.
* **Orientation**: the attitude export is relative to the first sample (not gravity-aligned), so it is
  not used: a phyphox recording has ``game_rv = None`` (the 6-axis filter gives it one).

Gravity-included acceleration: the accelerometer set, else linear acceleration plus gravity (interpolated
onto its times). The gyroscope is required. Everything is put on the accelerometer's time stamps
(gyroscope interpolated, no interpolation across a gap over ``SENSOR_GAP_S``).
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import conventions, tables, timebase
from .recording import Recording, RecordingError
from .resample import onto_timeline, sorted_unique, within_spans

SENSOR_GAP_S = 0.5
SNIFF_FILES = 64  # CSV headers looked at to recognise an export (a folder of many CSVs is not read through)
ACCEL, LINEAR, GRAVITY, GYRO = "accelerometer", "linear acceleration", "gravity", "gyroscope"
# a set's file name that names its sensor (a Gravity set's columns are called "Acceleration x")
FILE_SENSORS = {"accelerometer": ACCEL, "acceleration": ACCEL, "linear acceleration": LINEAR,
                "gravity": GRAVITY, "gyroscope": GYRO}
COLUMN_SENSORS = (("linear acceleration", LINEAR), ("acceleration", ACCEL), ("gravity", GRAVITY),
                  ("gyroscope", GYRO))
UNIT_SCALES = {"m/s^2": 1.0, "m/s²": 1.0, "m/s2": 1.0, "rad/s": 1.0, "deg/s": math.pi / 180.0,
               "°/s": math.pi / 180.0, "g": 9.81}  # phyphox's own g is 9.81
_COLUMN = re.compile(r"^(?P<what>.*?)\s*(?P<axis>[xyz])\s*\((?P<unit>[^)]*)\)\s*$", re.IGNORECASE)
_TIME = re.compile(r"^(time|t)\s*\(s\)$", re.IGNORECASE)


def _data_files(files: tables.FileSet) -> List[tables.Source]:
    return [s for rel, s in files.files.items()
            if rel.lower().endswith(".csv") and not rel.lower().startswith("meta/") and "/meta/" not in rel.lower()]


def _header(source: tables.Source) -> Tuple[List[str], str]:
    try:
        return tables.read_header(source)
    except RecordingError:
        return [], ","


def is_phyphox(files: tables.FileSet) -> bool:
    """Do ``files`` hold a phyphox export: a CSV whose first column is ``Time (s)``, or ``meta/device.csv``?"""
    if any(rel.lower().endswith("meta/device.csv") for rel in files.files):
        return True
    for source in _data_files(files)[:SNIFF_FILES]:
        names, _ = _header(source)
        if names and _TIME.match(names[0]):
            return True
    return False


def _sensor_columns(source: tables.Source, names: List[str]) -> Dict[str, Dict[str, Tuple[int, int, float]]]:
    """sensor -> axis -> (time column, value column, unit scale) of one CSV: each value column is timed by
    the nearest ``Time (s)`` column on its left; the file's name names the sensor when it is one."""
    stem = source.basename.rsplit(".", 1)[0].strip().lower()
    by_file = FILE_SENSORS.get(stem)
    found: Dict[str, Dict[str, Tuple[int, int, float]]] = {}
    time_col = None
    for i, name in enumerate(names):
        if _TIME.match(name):
            time_col = i
            continue
        m = _COLUMN.match(name)
        if m is None or time_col is None:
            continue
        what, unit = m.group("what").strip().lower(), m.group("unit").strip().lower()
        sensor = by_file or next((s for prefix, s in COLUMN_SENSORS if what.startswith(prefix)), None)
        if sensor is None or unit not in UNIT_SCALES:
            continue
        found.setdefault(sensor, {}).setdefault(m.group("axis").lower(), (time_col, i, UNIT_SCALES[unit]))
    return {s: axes for s, axes in found.items() if len(axes) == 3}


class _Stream:
    def __init__(self, name: str, t: np.ndarray, values: np.ndarray, malformed: int, duplicates: int):
        self.name, self.t, self.values, self.malformed, self.duplicates = name, t, values, malformed, duplicates


def _read_sensor(source: tables.Source, sensor: str, axes: Dict[str, Tuple[int, int, float]],
                 delimiter: str) -> _Stream:
    """One sensor's three columns and their time column (one time column: phyphox times each set's sensor)."""
    time_cols = {axes[a][0] for a in "xyz"}
    if len(time_cols) != 1:
        raise RecordingError(f"{source.name}: the {sensor} x, y, z columns have different time columns")
    cols = [time_cols.pop()] + [axes[a][1] for a in "xyz"]
    table = tables.read_table(source, lambda header: cols, ((0, 1), (1, 4)), delimiter=delimiter)
    t, values = table.fields[0][:, 0], table.fields[1] * np.array([axes[a][2] for a in "xyz"])
    problem = timebase.time_problem(t)
    if problem:
        raise RecordingError(f"{source.name}: column Time (s): {problem}")
    keep = np.isfinite(t) & np.isfinite(values).all(axis=1)  # NaN pads a shorter column in a shared set
    t, values, duplicates = sorted_unique(t[keep], values[keep])
    return _Stream(f"{source.basename} ({sensor})", t, values, table.malformed, duplicates)


def read_time_reference(files: tables.FileSet) -> List[Tuple[str, float, float]]:
    """``meta/time.csv``'s events: (event, experiment time s, system time s since the epoch); [] if none."""
    for rel, source in files.files.items():
        if rel.lower().endswith("meta/time.csv"):
            text = source.head(1 << 16).decode("utf-8", "replace").lstrip("\ufeff")
            first = text.split("\n", 1)[0]
            delimiter = max(tables.DELIMITERS, key=first.count)
            rows = list(csv.reader(text.splitlines(), delimiter=delimiter))[1:]
            events = []
            for row in rows:
                if len(row) >= 3:
                    try:
                        events.append((row[0].strip().upper(), float(row[1].replace(",", ".")),
                                       float(row[2].replace(",", "."))))
                    except ValueError:
                        continue
            return events
    return []


def to_system_time(t: np.ndarray, events: List[Tuple[str, float, float]]) -> Optional[np.ndarray]:
    """Experiment times ``t`` on the system clock: each sample after the START it belongs to (the last START
    at or before its experiment time) is that START's system time plus the experiment time since it, so a
    pause becomes a gap. None without a usable START."""
    starts = sorted((exp, sys_t) for kind, exp, sys_t in events if kind == "START" and np.isfinite(sys_t))
    if not starts:
        return None
    exp = np.array([s[0] for s in starts])
    sys_t = np.array([s[1] for s in starts])
    k = np.clip(np.searchsorted(exp, t, side="right") - 1, 0, len(starts) - 1)
    return sys_t[k] + (t - exp[k])


def read_device(files: tables.FileSet) -> Dict[str, str]:
    """``meta/device.csv``'s properties (empty when there is none)."""
    for rel, source in files.files.items():
        if rel.lower().endswith("meta/device.csv"):
            text = source.head(1 << 16).decode("utf-8", "replace").lstrip("\ufeff")
            delimiter = max(tables.DELIMITERS, key=text.split("\n", 1)[0].count)
            rows = list(csv.reader(text.splitlines(), delimiter=delimiter))[1:]
            return {r[0].strip(): r[1].strip() for r in rows if len(r) >= 2}
    return {}


def _recording_name(path: Path) -> str:
    return path.stem if path.suffix.lower() in (".zip", ".csv") else path.name


def read_phyphox(path, files: Optional[tables.FileSet] = None) -> Recording:
    """Read a phyphox export (zip, folder, one CSV, or ``files`` already listed) into a
    :class:`~tinyio_runtime.recording.Recording` (``kind="phyphox"``, ``game_rv=None``). Raises
    :class:`RecordingError` (one line) naming what is there and what is missing."""
    p = Path(path)
    files = files or (tables.FileSet.of(p) if p.is_dir() or tables.is_zip(p)
                      else tables.FileSet(p.parent, {p.name: tables.Source(p)}))
    columns: Dict[str, Tuple[tables.Source, Dict[str, Tuple[int, int, float]], str]] = {}
    seen = []
    for source in _data_files(files):
        names, delimiter = _header(source)
        for sensor, axes in _sensor_columns(source, names).items():
            columns.setdefault(sensor, (source, axes, delimiter))
        seen.append(f"{source.basename} ({', '.join(n for n in names if n) or 'no header'})")
    have = ", ".join(seen) or "no CSV files"
    if GYRO not in columns:
        raise RecordingError(f"{p}: no gyroscope: a phyphox export needs 'Gyroscope x (rad/s)' columns "
                             f"(it has {have})")
    streams = {s: _read_sensor(src, s, axes, d) for s, (src, axes, d) in columns.items()}
    if ACCEL in streams:
        accel, accel_from = streams[ACCEL], streams[ACCEL].name
    elif LINEAR in streams and GRAVITY in streams:
        lin, grav = streams[LINEAR], streams[GRAVITY]
        inside = within_spans(lin.t, grav.t) if grav.t.size >= 2 else np.zeros(lin.t.shape[0], bool)
        (g_at,), ok = onto_timeline(lin.t[inside], [(grav.t, grav.values, False)], SENSOR_GAP_S)
        keep = np.flatnonzero(inside)[ok]
        accel = _Stream(f"{lin.name} + {grav.name}", lin.t[keep], lin.values[keep] + g_at[ok],
                        lin.malformed + grav.malformed, lin.duplicates)
        accel_from = accel.name
    else:
        raise RecordingError(f"{p}: no gravity-included accelerometer: a phyphox export needs 'Acceleration x "
                             f"(m/s^2)' columns (acceleration with g), or linear acceleration with gravity "
                             f"(it has {have})")
    gyro = streams[GYRO]
    for s in (accel, gyro):
        if s.t.size < 2:
            raise RecordingError(f"{p}: {s.name} has {s.t.size} usable samples (at least 2 needed)")
    inside = within_spans(accel.t, gyro.t)
    if np.count_nonzero(inside) < 2:
        raise RecordingError(f"{p}: the accelerometer ({accel_from}) and {gyro.name} do not overlap in time")
    t, a = accel.t[inside], accel.values[inside]
    (g,), ok = onto_timeline(t, [(gyro.t, gyro.values, False)], SENSOR_GAP_S)
    t, a, g = t[ok], a[ok], g[ok]
    device = read_device(files)
    platform = device.get("deviceBaseOS", "").strip().lower() or None
    events = read_time_reference(files)
    on_system = to_system_time(t, events) if events else None
    meta = {"orientation": None, "accel_source": accel_from, "gyro_source": gyro.name,
            "clock": "experiment time (s since the start, pauses left out)",
            "duplicate_timestamps": {s.name: s.duplicates for s in (accel, gyro) if s.duplicates},
            "dropped_in_sensor_gaps": int(np.count_nonzero(~ok)), "platform": platform}
    if on_system is not None and np.all(np.diff(on_system) > 0):
        t = on_system
        meta["clock"] = "system time (s since the epoch) from meta/time.csv: pauses are gaps"
    if device:
        meta["device"] = device
    # phyphox writes Android's convention on both platforms (it converts iOS's g itself)
    convention = conventions.accel_convention(a, None, "android")
    if convention.factor != 1.0:
        a *= convention.factor
    meta["accel_convention"] = convention.as_meta()
    if convention.note:
        meta["accel_converted"] = convention.note
    return Recording(name=_recording_name(p), path=p, kind="phyphox", t=t, gyro=g, accel=a, game_rv=None,
                     malformed_rows=accel.malformed + gyro.malformed, meta=meta)
