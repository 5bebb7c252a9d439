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
accelerometer's time stamps where the streams exist: gyroscope linearly interpolated, orientation slerped.
An accelerometer sample whose bracketing gyroscope or orientation samples are more than ``SENSOR_GAP_S``
apart is dropped (there is nothing to interpolate), so the reckoner sees the hole as a gap. The game
rotation vector is used for the orientation when the log has one (as RoNIN does: it does not jump with
indoor magnetic disturbances), else the rotation vector; :attr:`Recording.meta` says which. A log with
neither is read too, with ``game_rv = None`` (the 6-axis filter of :mod:`tinyio_runtime.orientation` gives
it one); accelerometer and gyroscope are required.

**Streaming, bounded memory.** The file is read twice in 1 MB chunks: once to count the records per type
(to size the output arrays once and to choose the orientation stream), once to parse them. Lines of each
sensor wait in a small sorted buffer until every stream is :data:`REORDER_S` past them, then the
accelerometer samples are put on the timeline and written into the output arrays: memory is the
recording's arrays plus a few seconds of lines, whatever the file's length, and a line longer than
:data:`~tinyio_runtime.tables.MAX_LINE_BYTES` is skipped without being held whole. A line that comes, in a
later chunk of the file, more than :data:`REORDER_S` behind the newest line of its sensor would change samples
already written: it is dropped and counted (``meta["late_lines"]``; the 571 real walks of site1 have none:
their lines are in time order). Otherwise the result is the same as sorting the whole file (checked bit for
bit against the whole-file reader on those walks and the conformance kit's event log).

Waypoints become sparse ground truth (``Recording.gt_kind == "waypoints"``). Uncalibrated sensors and
every other record type are ignored and counted per type; unparseable lines (wrong field count,
non-numeric, non-finite or absurd values: beyond ``MAX_ABS_VALUE``, or a time stamp of more than 19
digits) are counted in :attr:`Recording.malformed_rows` (absurd ones also in ``meta["absurd_lines"]``),
never fatal. A corrupt gzip stream (damaged bytes inside the file) is one :class:`RecordingError` line:
what was decoded before the damage cannot be trusted. Time stamps that are not milliseconds (seconds,
microseconds, nanoseconds) or that repeat for most lines are named, not misread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import tables, timebase
from .recording import Recording, RecordingError
from .resample import bracket, onto_timeline, sorted_unique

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
GZIP_MAGIC = tables.GZIP_MAGIC
LOG_SUFFIXES = (".txt", ".log", ".gz")  # names that are read as logs unless they hold this runtime's CSV
GZ_LOG_SUFFIXES = (".txt.gz", ".log.gz")  # in a folder, always taken for logs (a broken one is reported)

MAX_XYZ_NORM_SQ = 1.0 + 1e-2  # rotation vectors beyond this are not unit-quaternion parts (float noise allowed)
MAX_ABS_VALUE = 1e6  # no sensor reads this (phones saturate near 160 m/s^2, 35 rad/s): an absurd value
MAX_TIME_DIGITS = 19  # a longer time stamp is no Unix time in any unit
REORDER_S = 2.0  # a line up to this far behind the newest line of its sensor is sorted in
BLOCK_LINES = 65536  # lines parsed between two merges
QUANTISED_HINT_FRACTION = 0.5  # repeats above this with 1 ms steps: the stamps are likely whole seconds
HEAD_SAMPLES = 4096  # the first lines of a stream tell its time unit (bounded work, whatever the length)

_RECORD_KINDS = tuple(FIELD_COUNTS)
_ROTATIONS = (ROTATION, GAME_ROTATION)
_KIND_OF = {k.encode(): k for k in _RECORD_KINDS}
_HEADER_KEYS = ("startTime", "endTime", "Brand", "Model", "AndroidName", "APILevel", "SiteID", "FloorName")


def _open_binary(path: Path):
    """The file as a binary stream, decompressing gzip (recognised by its magic bytes, not its name)."""
    return tables.Source(Path(path)).open_binary()


def _is_record_line(parts: List[bytes]) -> bool:
    return len(parts) >= 2 and parts[1].startswith(b"TYPE_") and parts[0].isdigit()


def sniff_android_log(path) -> bool:
    """Does ``path`` look like an Android sensor log (a ``<unix ms> TYPE_...`` line or a ``# startTime:``
    header among its first lines)? Reads at most ``SNIFF_READ`` bytes; never raises: unreadable files are
    simply not logs."""
    head = tables.Source(Path(path)).head(SNIFF_READ)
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
    except tables.READ_ERRORS as exc:
        raise tables.read_error(str(path), exc) from None
    if not head.strip():
        raise RecordingError(f"{path}: empty file")
    if b"\x00" in head:
        raise RecordingError(f"{path}: not a text file (binary data)")


# --------------------------------------------------------------------------- pass 1: records per type
_TOKENS = {ACCEL: b"TYPE_ACCELEROMETER", GYRO: b"TYPE_GYROSCOPE", ROTATION: b"TYPE_ROTATION_VECTOR",
           GAME_ROTATION: b"TYPE_GAME_ROTATION_VECTOR"}
_LONGER = {ACCEL: b"TYPE_ACCELEROMETER_", GYRO: b"TYPE_GYROSCOPE_"}  # the uncalibrated ones share the prefix


def count_records(path) -> Dict[str, int]:
    """Upper bounds on the usable lines per sensor type (occurrences of the type's name, read in 1 MB
    chunks), to size arrays and choose the orientation stream before parsing. Raises RecordingError."""
    tokens = list(_TOKENS.values()) + list(_LONGER.values())
    found = dict.fromkeys(tokens, 0)
    overlap = max(len(t) for t in tokens) - 1
    tail = b""
    try:
        with _open_binary(Path(path)) as f:
            for chunk in iter(lambda: f.read(tables.READ_CHUNK), b""):
                data = tail + chunk  # a name cut by a chunk boundary is counted once, in the later chunk
                for token in tokens:
                    found[token] += data.count(token)
                tail = data[-overlap:]
    except tables.READ_ERRORS as exc:
        raise tables.read_error(str(path), exc) from None
    counts = {kind: found[token] for kind, token in _TOKENS.items()}
    for kind, longer in _LONGER.items():
        counts[kind] -= found[longer]
    return counts


# --------------------------------------------------------------------------- pass 2: parse and merge
def _parse_values(parts: List[bytes], counts: Tuple[int, ...]) -> Tuple[Optional[List[float]], bool]:
    """The numbers after the type field (None when the line is malformed) and whether a number is absurd."""
    if len(parts) - 2 not in counts:
        return None, False
    try:
        vals = [float(v) for v in parts[2:]]
    except ValueError:
        return None, False
    if not all(math.isfinite(v) for v in vals):
        return None, False
    if any(abs(v) > MAX_ABS_VALUE for v in vals):
        return None, True
    return vals, False


class _Stream:
    """One sensor's lines not yet used, sorted by time, the first line of each repeated time stamp kept.

    ``bound``: a later line earlier than this would change samples already written (late: dropped and
    counted); ``newest``: the newest time seen.
    """

    def __init__(self, kind: str, width: int, is_quaternion: bool = False):
        self.kind, self.width, self.is_quaternion = kind, width, is_quaternion
        self.t = np.zeros(0)
        self.v = np.zeros((0, width))
        self.newest = -math.inf
        self.bound = -math.inf
        self.lines = 0  # usable lines
        self.duplicates = 0
        self.late = 0
        self.head: List[float] = []  # the first HEAD_SAMPLES times, for the time unit
        self.min_step = math.inf  # the smallest step between distinct times seen side by side

    def add(self, t: np.ndarray, v: np.ndarray) -> None:
        """Sort the new lines ``t`` (s), ``v`` in (file order) with the waiting ones."""
        if not t.size:
            return
        self.lines += t.shape[0]
        if len(self.head) < HEAD_SAMPLES:
            self.head.extend(t[:HEAD_SAMPLES - len(self.head)].tolist())
        at_bound = t == self.bound  # a repeat of a line already written, or of the waiting one at the bound
        early = t < self.bound
        if early.any() or at_bound.any():
            repeat = at_bound | (early & np.isin(t, self.t))
            self.duplicates += int(np.count_nonzero(repeat))
            self.late += int(np.count_nonzero(early & ~repeat))
            keep = ~(early | at_bound)
            t, v = t[keep], v[keep]
        if not t.size:
            return
        self.newest = max(self.newest, float(t.max()))
        both_t, both_v = np.concatenate([self.t, t]), np.concatenate([self.v, v])
        self.t, self.v, repeats = sorted_unique(both_t, both_v)
        self.duplicates += repeats
        if self.t.shape[0] > 1:
            self.min_step = min(self.min_step, float(np.min(np.diff(self.t))))


@dataclass
class _Outputs:
    """The recording's arrays, allocated once (``capacity`` rows: the accelerometer lines) and filled in
    time order."""

    capacity: int
    with_orientation: bool
    rows: int = 0
    t: np.ndarray = field(init=False)
    accel: np.ndarray = field(init=False)
    gyro: np.ndarray = field(init=False)
    q: Optional[np.ndarray] = field(init=False)

    def __post_init__(self):
        n = max(self.capacity, 1)
        self.t, self.accel, self.gyro = np.empty(n), np.empty((n, 3)), np.empty((n, 3))
        self.q = np.empty((n, 4)) if self.with_orientation else None

    def append(self, t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, q: Optional[np.ndarray]) -> None:
        n = t.shape[0]
        if self.rows + n > self.t.shape[0]:  # the count underestimated (cannot happen: kept for safety)
            size = max(2 * self.t.shape[0], self.rows + n)
            self.t = np.concatenate([self.t[:self.rows], np.empty(size - self.rows)])
            self.accel, self.gyro = (np.concatenate([a[:self.rows], np.empty((size - self.rows, 3))])
                                     for a in (self.accel, self.gyro))
            if self.q is not None:
                self.q = np.concatenate([self.q[:self.rows], np.empty((size - self.rows, 4))])
        sl = slice(self.rows, self.rows + n)
        self.t[sl], self.accel[sl], self.gyro[sl] = t, accel, gyro
        if self.q is not None:
            self.q[sl] = q
        self.rows += n


class _LogReader:
    """Pass 2: parses the log block by block and writes the accelerometer's timeline as it becomes final."""

    def __init__(self, path: Path, orientation: Optional[str], capacity: int, merge: bool = True):
        self.path, self.orientation, self.merge = path, orientation, merge
        self.acc = _Stream(ACCEL, 3)
        self.gyro = _Stream(GYRO, 3)
        self.ori = _Stream(orientation, 4, is_quaternion=True) if orientation else None
        self.others = [self.gyro] + ([self.ori] if self.ori else [])
        self.out = _Outputs(capacity, self.ori is not None)
        self.usable = dict.fromkeys(_RECORD_KINDS, 0)
        self.ignored: Dict[str, int] = {}
        self.header: Dict[str, str] = {}
        self.malformed = 0
        self.absurd = 0
        self.gap_drops = 0
        self.waypoints: List[float] = []
        self.overlong = 0

    # ---------------------------------------------------------------- lines
    def read(self) -> None:
        try:
            with _open_binary(self.path) as f:
                lines = tables.LineReader(f)
                for block in lines.blocks(BLOCK_LINES):
                    self._add_block(block)
                    self._emit(final=False)
                self.overlong = lines.overlong
        except tables.READ_ERRORS as exc:  # a corrupt or truncated gzip stream, a read error
            raise tables.read_error(str(self.path), exc) from None
        self.malformed += self.overlong
        self._emit(final=True)

    def _add_block(self, block: List[bytes]) -> None:
        times: Dict[str, List[float]] = {k: [] for k in _RECORD_KINDS}
        values: Dict[str, List[float]] = {k: [] for k in _RECORD_KINDS}
        for line in block:
            parts = line.split()
            if not parts:
                continue
            if parts[0].startswith(b"#"):
                self._add_header(parts)
                continue
            if not _is_record_line(parts):
                self.malformed += 1
                continue
            kind = _KIND_OF.get(parts[1])
            if kind is None:
                name = parts[1].decode("ascii", "replace")
                self.ignored[name] = self.ignored.get(name, 0) + 1
                continue
            vals, absurd = _parse_values(parts, FIELD_COUNTS[kind])
            if absurd or len(parts[0]) > MAX_TIME_DIGITS:
                self.absurd += 1
                vals = None
            if vals is None or (kind in _ROTATIONS and vals[0] * vals[0] + vals[1] * vals[1] + vals[2] * vals[2]
                                > MAX_XYZ_NORM_SQ):
                self.malformed += 1  # a rotation vector's x, y, z are a unit quaternion's: |xyz| <= 1
                continue
            self.usable[kind] += 1
            times[kind].append(float(parts[0]))
            width = KEPT[kind]
            values[kind].extend((vals + [math.nan] * width)[:width])
        self.waypoints.extend(v for pair in zip(times[WAYPOINT], values[WAYPOINT][::2], values[WAYPOINT][1::2])
                              for v in pair)
        if not self.merge:  # a required stream is missing: only the counts are needed, for the message
            return
        for stream in [self.acc] + self.others:
            kind = stream.kind
            t = np.array(times[kind], np.float64) / 1000.0
            v = np.array(values[kind], np.float64).reshape(-1, KEPT[kind])
            stream.add(t, rotation_vector_to_quat(v) if stream.is_quaternion else v)

    def _add_header(self, parts: List[bytes]) -> None:
        for item in parts[1:]:
            key, sep, value = item.decode("utf-8", "replace").partition(":")
            if sep and key in _HEADER_KEYS:
                self.header[key] = value

    # ---------------------------------------------------------------- merge
    def _final_count(self) -> int:
        """How many waiting accelerometer samples no line still to come can change (see the docstring)."""
        acc = self.acc
        m = int(np.searchsorted(acc.t, acc.newest - REORDER_S, side="right"))
        for s in self.others:
            if m == 0 or s.t.shape[0] < 2:
                return 0
            after = np.searchsorted(s.t, acc.t[:m], side="left")  # the first sample at or after each time
            hi = np.clip(after, 1, s.t.shape[0] - 1)
            settled = (after < s.t.shape[0]) & (s.t[hi] <= s.newest - REORDER_S)
            m = m if settled.all() else int(np.argmin(settled))
        return m

    def _emit(self, final: bool) -> None:
        acc = self.acc
        if not acc.t.size or any(s.t.shape[0] < 2 for s in self.others):
            return  # nothing to write yet (a missing stream is named at the end)
        m = acc.t.shape[0] if final else self._final_count()
        if m == 0:
            return
        ta, va = acc.t[:m], acc.v[:m]
        inside = np.ones(m, bool)
        for s in self.others:
            inside &= (ta >= s.t[0]) & (ta <= s.t[-1])
        ti = ta[inside]
        if ti.size:
            (g, *q), ok = onto_timeline(ti, [(s.t, s.v, s.is_quaternion) for s in self.others], SENSOR_GAP_S)
            self.out.append(ti[ok], va[inside][ok], g[ok], q[0][ok] if q else None)
            self.gap_drops += int(np.count_nonzero(~ok))
        last = ti[-1] if ti.size else ta[-1]
        for s in self.others:
            lo, hi, _ = bracket(s.t, np.array([last]))
            s.bound = max(s.bound, float(s.t[hi[0]]))
            if ti.size:
                s.t, s.v = s.t[lo[0]:], s.v[lo[0]:]  # later samples bracket from lo on
        acc.bound = float(ta[-1])
        acc.t, acc.v = acc.t[m:], acc.v[m:]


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


def _recording_name(path: Path) -> str:
    name = path.name
    for suffix in (".gz", ".txt", ".log"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
    return name


def _line_counts(reader: _LogReader) -> Dict[str, int]:
    """Usable lines per record type and the ignored types' lines, for messages and reports."""
    out = {k: n for k, n in reader.usable.items() if n}
    out.update(reader.ignored)
    return out


def _missing_message(path: Path, reader: _LogReader, missing: List[str]) -> str:
    counts = _line_counts(reader)
    has = ", ".join(f"{k} x{n}" for k, n in sorted(counts.items())) or "no sensor lines"
    extra = f"; {reader.malformed} malformed lines" if reader.malformed else ""
    return f"{path}: cannot dead-reckon: no {' or '.join(missing)} lines (the file has {has}{extra})"


def _time_problem(stream: _Stream) -> Optional[str]:
    """Why a stream's time stamps are not the format's milliseconds (quantised, or in another unit), or None.
    From counts kept while reading and the stream's first lines: no pass over the whole recording."""
    quantum_ms = round(stream.min_step * 1000.0, 6) if math.isfinite(stream.min_step) else 0.0
    quantised = timebase.quantised_message(stream.lines, stream.duplicates, quantum_ms, "ms")
    if quantised:
        if stream.duplicates > QUANTISED_HINT_FRACTION * stream.lines and quantum_ms == 1.0:
            quantised += " (steps of 1 between distinct stamps: whole seconds, not milliseconds?)"
        return f"{stream.kind} {quantised}"
    step_ms = timebase.median_step(np.sort(np.array(stream.head))) * 1000.0
    units = timebase.plausible_units(step_ms)
    if not units or "milliseconds" in units:
        return None
    unit = units[-1]
    scale = dict(timebase.TIME_UNITS)[unit]
    return (f"{stream.kind} time stamps look like {unit}, not the format's milliseconds (median step "
            f"{step_ms:.6g}: {1.0 / (step_ms * scale):.4g} Hz in {unit}, {1000.0 / step_ms:.3g} Hz in milliseconds)")


def _orientation_candidates(counts: Dict[str, int]) -> List[Optional[str]]:
    return [k for k in (GAME_ROTATION, ROTATION) if counts[k] >= 2] + [None]


def read_android_log(path) -> Recording:
    """Read an Android sensor log (plain or gzip) into a :class:`~tinyio_runtime.recording.Recording`.

    ``kind="android"``, times in seconds (Unix epoch, float64), ``game_rv`` the orientation (game rotation
    vector when present, else rotation vector, else None; ``meta["orientation"]`` says which), waypoints
    as ``gt_t``/``gt_xy`` with ``gt_kind="waypoints"``. ``meta`` also holds the lines per type
    (``"lines"``), the ignored types, repeated time stamps dropped per stream, late and absurd lines and
    the header fields. Raises :class:`~tinyio_runtime.recording.RecordingError` (one line) when the file
    cannot be used.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"{p}: no such file" if not p.exists() else f"{p}: not a file")
    _check_text(p)
    counts = count_records(p)
    merge = counts[ACCEL] >= 2 and counts[GYRO] >= 2
    for orientation in _orientation_candidates(counts):
        reader = _LogReader(p, orientation, counts[ACCEL], merge)
        reader.read()
        if orientation is None or reader.usable[orientation] >= 2:
            break  # else that stream's lines were all malformed: the next candidate
    if not any(reader.usable.values()) and not reader.ignored:
        raise RecordingError(f"{p}: not an Android sensor log (no '<unix ms> TYPE_...' lines"
                             + (f"; {reader.malformed} unreadable lines)" if reader.malformed else ")"))
    missing = [k for k in (ACCEL, GYRO) if reader.usable[k] < 2]
    if missing:
        raise RecordingError(_missing_message(p, reader, missing))
    problem = _time_problem(reader.acc)  # before the overlap: time stamps in another unit leave none
    if problem:
        raise RecordingError(f"{p}: {problem}")
    out = reader.out
    if out.rows < 2:
        streams = f"gyroscope and {orientation}" if orientation else "gyroscope"
        raise RecordingError(f"{p}: the accelerometer and {streams} lines do not overlap in time")
    t = out.t[:out.rows]
    rec = Recording(name=_recording_name(p), path=p, kind="android", t=t, gyro=out.gyro[:out.rows],
                    accel=out.accel[:out.rows], game_rv=out.q[:out.rows] if out.q is not None else None,
                    malformed_rows=reader.malformed, gt_kind="waypoints")
    duplicates = {s.kind: s.duplicates for s in [reader.acc] + reader.others}
    if reader.waypoints:
        w = np.array(reader.waypoints, np.float64).reshape(-1, 3)
        wt, wxy, duplicates[WAYPOINT] = sorted_unique(w[:, 0] / 1000.0, w[:, 1:])
        rec.gt_t, rec.gt_xy = wt, wxy
    rec.meta = {
        "orientation": orientation,
        "lines": _line_counts(reader),
        "ignored": dict(sorted(reader.ignored.items())),
        "duplicate_timestamps": {k: v for k, v in duplicates.items() if v},
        "dropped_in_sensor_gaps": reader.gap_drops,
        "header": reader.header,
    }
    late = {s.kind: s.late for s in [reader.acc] + reader.others if s.late}
    if late:
        rec.meta["late_lines"] = late
    if reader.absurd:
        rec.meta["absurd_lines"] = reader.absurd
    if reader.overlong:
        rec.meta["overlong_lines"] = reader.overlong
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
