"""Reading raw Android sensor logs (the Indoor Location Competition 2.0 text format).

The format, plain text or gzip-compressed (``.txt``, ``.txt.gz``, ``.log``; recognised by its first lines,
not its name), one record per line, tab-separated::

    #	startTime:1574559495255
    #	Brand:OPPO	Model:PBCM10	AndroidName:8.1.0	APILevel:27
    1574559495301	TYPE_ACCELEROMETER	x	y	z	accuracy     m/s^2, device frame, gravity included
    1574559495301	TYPE_GYROSCOPE	x	y	z	accuracy         rad/s, device frame
    1574559495301	TYPE_ROTATION_VECTOR	x	y	z	accuracy    unit quaternion device -> east-north-up
    1574559495321	TYPE_GAME_ROTATION_VECTOR	x	y	z	accuracy    the same without the magnetometer
    1574559498910	TYPE_WAYPOINT	x	y                            ground truth, metres, floor-map frame
    #	endTime:1574559530255

The first field is Unix time in milliseconds. The rotation vector's fourth number is, in this format, the
sensor's accuracy status, not the quaternion's ``w``: ``w = sqrt(max(0, 1 - x^2 - y^2 - z^2))`` (Android's
own ``SensorManager.getQuaternionFromVector`` does the same). A line whose first four numbers form a unit
quaternion (``|x^2 + y^2 + z^2 + w^2 - 1| <= QUAT_NORM_TOL``) is read as ``x, y, z, w`` instead; where the
accuracy status happens to be 0 or 1 both readings give the same rotation, so the rule is safe.

Each sensor has its own jittered clock, with repeated and out-of-order time stamps. Each stream is sorted
and de-duplicated (the first line of a repeated time stamp is kept), then everything is put on the
accelerometer's time stamps where all three streams exist: gyroscope linearly interpolated, orientation
slerped. An accelerometer sample whose bracketing gyroscope or orientation samples are more than
``SENSOR_GAP_S`` apart is dropped (there is nothing to interpolate), so the reckoner sees the hole as a gap.
The game rotation vector is used for the orientation when the log has one (as RoNIN does: it does not jump
with indoor magnetic disturbances), else the rotation vector; :attr:`Recording.meta` says which.

Waypoints become sparse ground truth (``Recording.gt_kind == "waypoints"``). Uncalibrated sensors and
every other record type are ignored and counted per type; unparseable lines (wrong field count,
non-numeric or non-finite values) are counted in :attr:`Recording.malformed_rows`, never fatal.
"""

from __future__ import annotations

import gzip
import math
from array import array
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from .recording import Recording, RecordingError
from .resample import slerp_arrays

ACCEL = "TYPE_ACCELEROMETER"
GYRO = "TYPE_GYROSCOPE"
ROTATION = "TYPE_ROTATION_VECTOR"
GAME_ROTATION = "TYPE_GAME_ROTATION_VECTOR"
WAYPOINT = "TYPE_WAYPOINT"

# numbers after the type field that a usable line may carry (values, then optional accuracy / extras)
FIELD_COUNTS = {ACCEL: (3, 4), GYRO: (3, 4), ROTATION: (3, 4, 5), GAME_ROTATION: (3, 4, 5), WAYPOINT: (2,)}
# numbers kept per line (a rotation vector's 4th, accuracy or w, is kept to tell which; NaN when absent)
KEPT = {ACCEL: 3, GYRO: 3, ROTATION: 4, GAME_ROTATION: 4, WAYPOINT: 2}
QUAT_NORM_TOL = 1e-3  # a 4th number that makes |q| = 1 within this is the quaternion's w
SENSOR_GAP_S = 0.5  # no interpolation across a sensor gap longer than this (the reckoner's default max gap)
SNIFF_LINES = 64  # lines looked at to recognise the format
SNIFF_READ = 16384  # ... within this many (decompressed) bytes
SNIFF_BYTES = 4096  # bytes checked for NUL (a binary file)
GZIP_MAGIC = b"\x1f\x8b"
LOG_SUFFIXES = (".txt", ".log", ".gz")  # names that are read as logs unless they hold this runtime's CSV
GZ_LOG_SUFFIXES = (".txt.gz", ".log.gz")  # in a folder, always taken for logs (a broken one is reported)

MAX_XYZ_NORM_SQ = 1.0 + 1e-2  # rotation vectors beyond this are not unit-quaternion parts (float noise allowed)

_RECORD_KINDS = tuple(FIELD_COUNTS)
_ROTATIONS = (ROTATION, GAME_ROTATION)


def _open_binary(path: Path):
    """The file as a binary line stream, decompressing gzip (recognised by its magic bytes, not its name)."""
    with open(path, "rb") as f:
        magic = f.read(2)
    return gzip.open(path, "rb") if magic == GZIP_MAGIC else open(path, "rb")


def _is_record_line(parts: List[bytes]) -> bool:
    return len(parts) >= 2 and parts[1].startswith(b"TYPE_") and parts[0].isdigit()


def sniff_android_log(path) -> bool:
    """Does ``path`` look like an Android sensor log (a ``<unix ms> TYPE_...`` line or a ``# startTime:``
    header among its first lines)? Reads at most ``SNIFF_READ`` bytes; never raises: unreadable files are
    simply not logs."""
    try:
        with _open_binary(Path(path)) as f:
            head = f.read(SNIFF_READ)
    except (OSError, EOFError, ValueError):
        return False
    for line in head.split(b"\n")[:SNIFF_LINES]:
        parts = line.split()
        if parts and parts[0] == b"#" and len(parts) > 1 and parts[1].startswith(b"startTime:"):
            return True
        if _is_record_line(parts):
            return True
    return False


def _check_text(path: Path) -> None:
    try:
        with _open_binary(path) as f:
            head = f.read(SNIFF_BYTES)
    except (OSError, EOFError) as exc:
        raise RecordingError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    if not head.strip():
        raise RecordingError(f"{path}: empty file")
    if b"\x00" in head:
        raise RecordingError(f"{path}: not a text file (binary data)")


def _parse_values(parts: List[bytes], counts: Tuple[int, ...]) -> Optional[List[float]]:
    """The numbers after the type field, or None when the line is malformed."""
    if len(parts) - 2 not in counts:
        return None
    try:
        vals = [float(v) for v in parts[2:]]
    except ValueError:
        return None
    if not all(math.isfinite(v) for v in vals):
        return None
    return vals


class _LogLines:
    """Per-type raw records of one log, filled line by line (flat float64 arrays: 8 bytes a number, less
    than the text they come from)."""

    def __init__(self) -> None:
        self.times: Dict[str, array] = {k: array("d") for k in _RECORD_KINDS}
        self.values: Dict[str, array] = {k: array("d") for k in _RECORD_KINDS}
        self.ignored: Dict[str, int] = {}
        self.malformed = 0
        self.header: Dict[str, str] = {}

    def add_header(self, parts: List[bytes]) -> None:
        for item in parts[1:]:
            key, sep, value = item.decode("utf-8", "replace").partition(":")
            if sep and key in ("startTime", "endTime", "Brand", "Model", "AndroidName", "APILevel", "SiteID",
                               "FloorName"):
                self.header[key] = value

    def add(self, parts: List[bytes]) -> None:
        if not _is_record_line(parts):
            self.malformed += 1
            return
        kind = parts[1].decode("ascii", "replace")
        counts = FIELD_COUNTS.get(kind)
        if counts is None:
            self.ignored[kind] = self.ignored.get(kind, 0) + 1
            return
        vals = _parse_values(parts, counts)
        if vals is None or (kind in _ROTATIONS and vals[0] ** 2 + vals[1] ** 2 + vals[2] ** 2 > MAX_XYZ_NORM_SQ):
            self.malformed += 1  # a rotation vector's x, y, z are a unit quaternion's: |xyz| <= 1
            return
        self.times[kind].append(float(parts[0]) / 1000.0)
        width = KEPT[kind]
        self.values[kind].extend((vals + [math.nan] * width)[:width])

    def counts(self) -> Dict[str, int]:
        """Lines read per record type (usable and ignored types alike), for messages and reports."""
        out = {k: len(v) for k, v in self.times.items() if v}
        out.update(self.ignored)
        return out


def _read_lines(path: Path) -> _LogLines:
    log = _LogLines()
    try:
        with _open_binary(path) as f:
            for line in f:
                parts = line.split()
                if not parts:
                    continue
                if parts[0].startswith(b"#"):
                    log.add_header(parts)
                    continue
                log.add(parts)
    except (OSError, EOFError) as exc:  # a truncated gzip stream, a read error
        raise RecordingError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    return log


def _sorted_unique(log: _LogLines, kind: str) -> Tuple[np.ndarray, np.ndarray, int]:
    """One stream sorted by time, the first line of each repeated time stamp kept; and the count dropped."""
    ta = np.frombuffer(log.times[kind], np.float64)
    va = np.frombuffer(log.values[kind], np.float64).reshape(-1, KEPT[kind])
    order = np.argsort(ta, kind="stable")
    ta, va = ta[order], va[order]
    keep = np.ones(ta.shape[0], bool)
    keep[1:] = ta[1:] != ta[:-1]
    return ta[keep], va[keep], int(ta.shape[0] - np.count_nonzero(keep))


def rotation_vector_to_quat(values: np.ndarray) -> np.ndarray:
    """Android rotation-vector lines ``(n, k)`` (x, y, z[, accuracy or w, ...]) -> unit quaternions ``(n, 4)``
    (w, x, y, z), device -> world. See the module docstring for the 4th-number rule."""
    values = np.asarray(values, np.float64)
    xyz = values[:, :3]
    ss = np.sum(xyz * xyz, axis=1)
    w = np.sqrt(np.maximum(0.0, 1.0 - ss))
    if values.shape[1] >= 4:
        w4 = values[:, 3]
        is_w = np.abs(ss + w4 * w4 - 1.0) <= QUAT_NORM_TOL
        w = np.where(is_w, w4, w)
    q = np.concatenate([w[:, None], xyz], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _bracket(t_src: np.ndarray, t_query: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices ``lo``, ``hi`` of the source samples around each query time and the weight ``u`` in [0, 1]."""
    hi = np.clip(np.searchsorted(t_src, t_query, side="left"), 1, t_src.shape[0] - 1)
    lo = hi - 1
    span = t_src[hi] - t_src[lo]
    u = np.clip((t_query - t_src[lo]) / span, 0.0, 1.0)
    return lo, hi, u


def _onto_timeline(t: np.ndarray, t_gyro: np.ndarray, gyro: np.ndarray, t_ori: np.ndarray,
                   q: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gyro (linear) and orientation (slerp) at times ``t`` (all inside both streams' spans).

    Returns ``(gyro (n,3), q (n,4), ok (n,) bool)``: ``ok`` is False where a bracketing interval is longer
    than :data:`SENSOR_GAP_S` (nothing to interpolate from).
    """
    lo, hi, u = _bracket(t_gyro, t)
    g = gyro[lo] + u[:, None] * (gyro[hi] - gyro[lo])
    ok = (t_gyro[hi] - t_gyro[lo]) <= SENSOR_GAP_S
    lo_q, hi_q, u_q = _bracket(t_ori, t)
    qi = slerp_arrays(q[lo_q], q[hi_q], u_q)
    ok &= (t_ori[hi_q] - t_ori[lo_q]) <= SENSOR_GAP_S
    return g, qi, ok


def _recording_name(path: Path) -> str:
    name = path.name
    for suffix in (".gz", ".txt", ".log"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
    return name


def _missing_message(path: Path, log: _LogLines, missing: List[str]) -> str:
    counts = log.counts()
    has = ", ".join(f"{k} x{n}" for k, n in sorted(counts.items())) or "no sensor lines"
    extra = f"; {log.malformed} malformed lines" if log.malformed else ""
    return f"{path}: cannot dead-reckon: no {' or '.join(missing)} lines (the file has {has}{extra})"


def read_android_log(path) -> Recording:
    """Read an Android sensor log (plain or gzip) into a :class:`~tinyio_runtime.io.Recording`.

    ``kind="android"``, times in seconds (Unix epoch, float64), ``game_rv`` the orientation (game rotation
    vector when present, else rotation vector; ``meta["orientation"]`` says which), waypoints as
    ``gt_t``/``gt_xy`` with ``gt_kind="waypoints"``. ``meta`` also holds the lines per type
    (``"lines"``), the ignored types, repeated time stamps dropped per stream and the header fields.
    Raises :class:`~tinyio_runtime.io.RecordingError` (one line) when the file cannot be used.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{p}: no such file" if not p.exists() else f"{p}: not a file")
    _check_text(p)
    log = _read_lines(p)
    if not any(log.times.values()) and not log.ignored:
        raise RecordingError(f"{p}: not an Android sensor log (no '<unix ms> TYPE_...' lines"
                             + (f"; {log.malformed} unreadable lines)" if log.malformed else ")"))
    orientation = GAME_ROTATION if len(log.times[GAME_ROTATION]) >= 2 else ROTATION
    missing = [k for k in (ACCEL, GYRO) if len(log.times[k]) < 2]
    if len(log.times[orientation]) < 2:
        missing.append(f"{ROTATION}/{GAME_ROTATION}")
    if missing:
        raise RecordingError(_missing_message(p, log, missing))

    duplicates = {}
    t_acc, accel, duplicates[ACCEL] = _sorted_unique(log, ACCEL)
    t_gyr, gyro, duplicates[GYRO] = _sorted_unique(log, GYRO)
    t_ori, rv, duplicates[orientation] = _sorted_unique(log, orientation)
    q = rotation_vector_to_quat(rv)
    inside = (t_acc >= max(t_gyr[0], t_ori[0])) & (t_acc <= min(t_gyr[-1], t_ori[-1]))
    if np.count_nonzero(inside) < 2:
        raise RecordingError(f"{p}: the accelerometer, gyroscope and {orientation} lines do not overlap in time")
    t, accel = t_acc[inside], accel[inside]
    g, qi, ok = _onto_timeline(t, t_gyr, gyro, t_ori, q)

    rec = Recording(name=_recording_name(p), path=p, kind="android", t=t[ok], gyro=g[ok], accel=accel[ok],
                    game_rv=qi[ok], malformed_rows=log.malformed, gt_kind="waypoints")
    if log.times[WAYPOINT]:
        wt, wxy, duplicates[WAYPOINT] = _sorted_unique(log, WAYPOINT)
        rec.gt_t, rec.gt_xy = wt, wxy
    rec.meta = {
        "orientation": orientation,
        "lines": log.counts(),
        "ignored": dict(sorted(log.ignored.items())),
        "duplicate_timestamps": {k: v for k, v in duplicates.items() if v},
        "dropped_in_sensor_gaps": int(np.count_nonzero(~ok)),
        "header": log.header,
    }
    return rec


def find_android_logs(data) -> List[Path]:
    """The Android sensor logs at ``data``: the file itself, or a folder searched recursively.

    In a folder, every ``*.txt.gz``/``*.log.gz`` counts (a broken one is then reported, not silently passed
    over); a plain ``*.txt``/``*.log`` counts only when its first lines are a log's (so notes are not walks).
    """
    root = Path(data)
    if root.is_file():
        return [root] if sniff_android_log(root) or root.name.lower().endswith(
            LOG_SUFFIXES) else []
    if not root.is_dir():
        return []
    found = []
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        if any(part.startswith(".") for part in path.relative_to(root).parts):
            continue  # hidden files and folders (a tool's temporary staging) are never walks
        name = path.name.lower()
        if name.endswith(GZ_LOG_SUFFIXES) or (name.endswith((".txt", ".log")) and sniff_android_log(path)):
            found.append(path)
    return found
