"""Checking an app's port of the streaming pipeline against a conformance kit (numpy and stdlib only).

Every export writes a kit into ``conformance/`` beside the artifacts (``docs/streaming-contract.md``):
golden input windows with the outputs each exported precision gives on them, a raw IMU event stream, the
trajectory the reference reckoner produces from it, and a long segment built from it by a rule.  A port (Kotlin,
Swift, ...) runs the same inputs on the phone and writes what it got in the *port-output* format below;
:func:`check_outputs` compares that with the kit: every check it fails is named by its first value outside the
tolerance, with how many values are outside, and every check that passes by its margin (the worst difference
against its tolerance).

Port-output format, JSON (any subset of the sections, precisions, rows and counters)::

    {"windows":    {"fp32": [[vx, vy], ...]},              one row per golden window, in the kit's order (m/s)
     "trajectory": {"fp32": [[t, x, y(, vx, vy)], ...]},   one row per estimate of the stream (s, m, m, m/s, m/s)
     "long":       {"fp32": [[t, x, y, vx, vy], ...]},     one row per estimate of the long segment
     "inputs":     {"stream": {"<row>": [[...], ...]}},     the window [6][W] the port built for a trajectory row
     "counters":   {"samples": {"dropped_nonfinite": 2}}}  counters by source (samples, events, long)

or CSV, recognised by its header: ``precision,window,vx,vy`` (per-window outputs, ``window`` the golden
window's index) or ``t,x,y[,vx,vy]`` / ``precision,t,x,y[,vx,vy]`` (a trajectory; ``precision`` defaults to fp32).

Exit status of the command line: 0 conforms, 1 differs (every failing check named), 2 unusable input.

What a port is held to: the kit's tolerances, each capped at the project's bound for its precision
(:mod:`tinyio_runtime.rules`: a kit lives in the export folder, so its numbers may tighten a bound, never loosen
it), with the project's edge-case rule per precision; every value must be finite (NaN, +-Infinity or a number
beyond float64 such as a 400-digit integer is a difference, exit 1); int8 windows are also judged as verify judges
int8 files, by the median and 90th percentile of the per-window error; a trajectory's path length must be within
the precision's ATE bound of the kit's (a port at half speed differs); rows with vx, vy must add up (each position
the previous one plus the row's velocity times step / rate, to 1e-9 m: positions in float32 do not); the windows a
port builds must equal the reference's within float rounding; counters exactly. JSON files may start with a BOM (as
CSV files may); a JSON object that repeats a key is refused (exit 2): which value counts would be the parser's choice.

    python -m tinyio_runtime.conformance check port.json --kit artifacts/conformance
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from . import rules

KIT_DIRNAME = "conformance"
KIT_INDEX = "kit.json"
KIT_SCHEMA = 1
PRECISIONS = ("fp32", "fp16", "int8")
WINDOW_COLUMNS = ("vx", "vy")
TRAJECTORY_COLUMNS = ("t", "x", "y")
TRAJECTORY_FILE_COLUMNS = ("t", "x", "y", "vx", "vy")  # the kit's trajectory files; a port's rows may carry vx, vy
ROW_COLUMNS = TRAJECTORY_FILE_COLUMNS
SECTIONS = ("windows", "trajectory", "long", "inputs", "counters")
INPUT_SOURCES = ("stream", "long")
COUNTER_SOURCES = ("samples", "events", "long")
# Each position must be the previous one plus the velocity the port reports for that row times step / rate, in
# float64: a port that adds up positions in float32 is off by half a float32 spacing of x (6e-8 m at 1 m) per row
INTEGRATION_TOLERANCE_M = 1e-9
# The windows a port builds: the reference computes each value in float64 and rounds it to float32 once
INPUT_ULPS, INPUT_FLOOR = 4.0, 1e-7
INPUT_TOLERANCE_TEXT = (f"per value |x - x_kit| <= {INPUT_ULPS:g} float32 spacings at |x_kit| + {INPUT_FLOOR:g} "
                        "(rad/s or m/s^2): the reference rounds a float64 value to float32 once; a port doing the "
                        "same float64 steps in another order is within 1 spacing")
FP32_ADVICE = ("advice: check the pipeline with the fp32 model too (its bound is the tightest, 1e-4 m/s or the "
               "kit's), even when the app ships int8 or fp16: a pipeline bug that moves outputs less than the "
               "quantized bounds shows there")
DEFAULT_KIT = "artifacts/" + KIT_DIRNAME  # where `tinyio-export deploy` puts it
EXIT_CONFORMS, EXIT_DIFFERS, EXIT_UNUSABLE = 0, 1, 2


class ConformanceInputError(ValueError):
    """A kit or a port-output file that cannot be used (exit 2, one line)."""


def _num(value: Optional[float]) -> str:
    """A value at full precision (the shortest decimal that reads back to the same float64): times of 1.7e9 s
    that differ by 5 ms print differently."""
    if value is None:
        return "none"
    v = float(value)
    return repr(v) if math.isfinite(v) else str(v)


@dataclass(frozen=True)
class Difference:
    """A sample (or a rule over a section) of a port's output outside the kit's tolerance: the first one of its
    check, with how many of the check's values are outside (``count`` of ``total``)."""

    section: str  # "windows", "trajectory", "long", "inputs" or "counters"
    precision: str  # a precision; for inputs the stream ("stream", "long"), for counters the source
    row: int  # 0-based window index or trajectory row; -1 for a rule over the whole section
    column: str  # "vx", "vy", "t", "x", "y", "rows" for a missing / extra row, or the rule ("p50", "path_length")
    expected: Optional[float]
    got: Optional[float]
    tolerance: Optional[float]
    label: str = ""  # the golden window's name, or the trajectory row's time; for a section rule, its finding
    count: int = 1
    total: int = 1

    def message(self) -> str:
        """One line naming the sample, expected vs got (full precision) and the tolerance."""
        more = f" [{self.count} of {self.total} values outside]" if self.count > 1 else ""
        if self.row < 0:
            return f"{self.section} {self.precision}: {self.label}{more}"
        noun = {"windows": "window", "inputs": "row", "counters": "counter"}.get(self.section, "row")
        where = f"{self.section} {self.precision}: {noun} {self.row}" + (f" ({self.label})" if self.label else "")
        if self.section == "counters":
            return f"{self.section} {self.precision}: {self.column}: expected {self.expected:.0f}, got {self.got:.0f}"
        if self.column == "rows":
            if self.got is None:
                return f"{where}: expected a row, the port has none (it emitted {self.row} rows)"
            return f"{where}: the port has an extra row (the kit has {self.row} rows)"
        if self.got is not None and not math.isfinite(self.got):
            return f"{where} {self.column}: expected {_num(self.expected)}, got {_num(self.got)} (not a finite number)"
        diff = abs(self.got - self.expected) if self.got is not None and self.expected is not None else math.nan
        return (f"{where} {self.column}: expected {_num(self.expected)}, got {_num(self.got)} "
                f"(|diff| {diff:.3g} > tolerance {self.tolerance:.3g}){more}")


@dataclass
class Comparison:
    """One section and precision compared: its rows, the worst difference against its tolerance per quantity
    (the margin), and every check it fails (each with its first value and how many are outside)."""

    section: str
    precision: str
    rows: int
    margins: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    differences: List[Difference] = field(default_factory=list)

    @property
    def conforms(self) -> bool:
        return not self.differences

    def margin_text(self) -> str:
        parts = []
        for name, m in self.margins.items():
            if m.get("tolerance") is None:
                parts.append(f"{name} {m['text']}" if "text" in m else name)
                continue
            ratio = m["ratio"]
            share = "" if not math.isfinite(ratio) else f", {100 * ratio:.3g} % of it"
            parts.append(f"{name} worst {m['worst']:.3g} (tolerance {m['tolerance']:.3g}{share})")
        return "; ".join(parts)

    def to_dict(self) -> Dict[str, Any]:
        return {"section": self.section, "precision": self.precision, "rows": self.rows, "conforms": self.conforms,
                "margins": self.margins, "differences": [{**asdict(d), "message": d.message()}
                                                         for d in self.differences]}


@dataclass
class CheckResult:
    """What was compared (section, precision, rows, margins) and every difference found."""

    kit: str
    comparisons: List[Comparison] = field(default_factory=list)
    advice: List[str] = field(default_factory=list)

    @property
    def differences(self) -> List[Difference]:
        return [d for c in self.comparisons for d in c.differences]

    @property
    def difference(self) -> Optional[Difference]:
        """The first difference (in the order of the comparisons), or None."""
        found = self.differences
        return found[0] if found else None

    @property
    def passed(self) -> bool:
        return self.difference is None

    @property
    def compared(self) -> List[Dict[str, Any]]:
        return [{"section": c.section, "precision": c.precision, "rows": c.rows, "conforms": c.conforms}
                for c in self.comparisons]

    def to_dict(self) -> Dict[str, Any]:
        first = self.difference
        return {"kit": self.kit, "conforms": self.passed, "compared": [c.to_dict() for c in self.comparisons],
                "first_difference": None if first is None else {**asdict(first), "message": first.message()},
                "differences": [{**asdict(d), "message": d.message()} for d in self.differences],
                "advice": self.advice}


# ------------------------------------------------------------------------------------------------ the kit
def find_kit(path) -> Path:
    """The kit folder at ``path``: the folder holding ``kit.json``, or an export folder with ``conformance/``."""
    p = Path(path)
    for candidate in (p, p / KIT_DIRNAME):
        if (candidate / KIT_INDEX).is_file():
            return candidate
    raise ConformanceInputError(f"{p}: no conformance kit ({KIT_INDEX} not found there or in {p / KIT_DIRNAME})")


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: List[Tuple[str, Any]]) -> Dict[str, Any]:
    """A JSON object's members; a repeated key is refused (json's default keeps the last one silently)."""
    out: Dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(f"the key {key!r} appears twice in one object")
        out[key] = value
    return out


def _read_json(path: Path) -> Any:
    """A JSON file (UTF-8, a BOM allowed as in CSV files), its objects' keys unique; ConformanceInputError else."""
    try:
        return json.loads(path.read_text(encoding="utf-8-sig"), object_pairs_hook=_unique_keys)
    except OSError as exc:
        raise ConformanceInputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except _DuplicateKey as exc:
        raise ConformanceInputError(f"{path}: {exc}; which value counts would be the parser's choice") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConformanceInputError(f"{path}: not valid JSON ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise ConformanceInputError(f"{path}: nested too deeply to read") from None


def load_kit(path) -> Dict[str, Any]:
    """The kit's index with its expected arrays: ``windows[precision]`` (M, 2) and ``trajectory[precision]``
    (N, 3), the tolerances, and ``window_names``."""
    kit_dir = find_kit(path)
    index = _read_json(kit_dir / KIT_INDEX)
    if not isinstance(index, dict) or index.get("schema") != KIT_SCHEMA:
        raise ConformanceInputError(f"{kit_dir / KIT_INDEX}: not a conformance kit index of schema {KIT_SCHEMA}")
    try:
        windows = _read_json(kit_dir / index["windows"]["file"])
        expected_windows = {_precision(p, "kit windows"): _numbers(windows["outputs"][p]["velocity"], 2,
                                                                   f"kit windows {p}", finite=True)
                            for p in windows["outputs"]}
        n_edge = _edge_count(windows, expected_windows)
        speed = _kit_speed(expected_windows, n_edge)
        window_bounds = {p: window_bounds_of(p, windows["outputs"][p]["tolerance"], speed)
                         for p in expected_windows}
        window_tol = {p: window_tolerances(expected_windows[p], windows["outputs"][p]["tolerance"], n_edge,
                                           precision=p, speed=speed) for p in expected_windows}
        trajectories = {_precision(p, "kit trajectory"): read_trajectory_rows(kit_dir / entry["file"])
                        for p, entry in index["trajectory"].items()}
        trajectory_tol = {p: capped_trajectory_tolerance(p, entry["tolerance"],
                                                         window_bounds.get(p, rules.window_ceilings(p, speed)))
                          for p, entry in index["trajectory"].items()}
        names = list(windows["names"])
        inputs = {"stream": _stream_inputs(windows, names, n_edge)}
        long = None
        if "long" in index:
            long = _read_json(kit_dir / index["long"]["file"])
            rows = [int(r) for r in long["windows"]["rows"]]
            x = np.asarray(long["inputs"], np.float64).astype(np.float32)
            if x.shape[0] != len(rows):
                raise ValueError("long segment: a window per recorded row expected")
            inputs["long"] = dict(zip(rows, x))
            long["windows"]["outputs"] = {_precision(p, "kit long"): _numbers(v, 2, f"kit long {p}", finite=True)
                                          for p, v in long["windows"]["outputs"].items()}
            long["checkpoints"] = _numbers(long["checkpoints"], 2, "kit long checkpoints", finite=True)
        counters = {}
        stream = index.get("stream", {})
        for source in ("samples", "events"):
            if isinstance(stream.get(source, {}).get("counters"), dict):
                counters[source] = dict(stream[source]["counters"])
        if long is not None and isinstance(long.get("counters"), dict):
            counters["long"] = dict(long["counters"])
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, ConformanceInputError):
            raise
        raise ConformanceInputError(f"{kit_dir}: incomplete conformance kit ({type(exc).__name__}: {exc})") from None
    return {"dir": kit_dir, "index": index, "windows": expected_windows, "window_tolerance": window_tol,
            "window_bounds": window_bounds, "edge_cases": n_edge, "window_names": names,
            "trajectory": trajectories, "trajectory_tolerance": trajectory_tol, "inputs": inputs, "long": long,
            "counters": counters, "speed": speed}


def _stream_inputs(windows: Mapping[str, Any], names: List[str], n_edge: int) -> Dict[int, np.ndarray]:
    """trajectory row -> the golden input window the reference built for it (the kit's stream windows)."""
    rows = windows.get("stream_rows")
    if rows is None:  # a kit without the list: the rows are in the names ("stream window 72 (...)")
        rows = [int(n.split()[2]) for n in names[n_edge:] if n.startswith("stream window ")]
        if len(rows) != len(names) - n_edge:
            return {}
    if "inputs" not in windows or len(rows) != len(names) - n_edge:
        return {}
    x = np.asarray(windows["inputs"], np.float64).astype(np.float32)
    return {int(r): x[n_edge + i] for i, r in enumerate(rows)}


def reader_counters(reader_counts: Mapping[str, Any]) -> Dict[str, int]:
    """The reader's counts of kit.json (stream.events.reader_counts) as the flat counters a port reports."""
    return {"merged_samples": int(reader_counts["samples"]), "malformed_lines": int(reader_counts["malformed_lines"]),
            "duplicate_lines": int(sum(reader_counts.get("duplicate_timestamps", {}).values())),
            "dropped_in_sensor_gaps": int(reader_counts["dropped_in_sensor_gaps"]),
            "late_lines": int(sum(reader_counts.get("late_lines", {}).values()))}


def _edge_count(windows: Mapping[str, Any], expected: Mapping[str, np.ndarray]) -> int:
    """The number of leading edge-case windows: an integer below the window count (a claim of the kit, so bounded:
    at least one stream window is always judged by the stream rule)."""
    count = windows.get("edge_cases", 0)
    rows = min((len(v) for v in expected.values()), default=0)
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count < max(rows, 1):
        raise ConformanceInputError(f"the kit's edge_cases is {count!r}: expected an integer from 0 to {rows - 1}")
    return count


def _kit_speed(expected: Mapping[str, np.ndarray], n_edge: int) -> float:
    """The typical speed of the kit's stream windows (fp32's when it has them): int8's bounds are fractions of it."""
    reference = expected.get("fp32", next(iter(expected.values()), np.zeros((0, 2))))
    return rules.typical_speed(reference[n_edge:])


def _bound(value: Any, cap: float, what: str) -> float:
    """A kit's tolerance `value`, capped at the project's `cap`; a value that is not a finite number >= 0 is an
    unusable kit."""
    if value is None:
        return float(cap)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ConformanceInputError(f"the kit's {what} is {value!r}: a tolerance must be a finite number >= 0")
    return min(float(value), float(cap))


def window_bounds_of(precision: str, tolerance: Mapping[str, Any], speed: float) -> Dict[str, float]:
    """The per-window bounds a port of `precision` is held to: the kit's, each capped at the project's
    (`rules.window_ceilings`); int8 has a median and a 90th-percentile bound besides the maximum."""
    if not isinstance(tolerance, Mapping):
        raise ConformanceInputError(f"the kit's {precision} window tolerance is not an object")
    ceilings = rules.window_ceilings(precision, speed)
    return {key: _bound(tolerance.get(key), cap, f"{precision} window tolerance {key}")
            for key, cap in ceilings.items()}


def capped_trajectory_tolerance(precision: str, tolerance: Mapping[str, Any],
                                bounds: Mapping[str, float]) -> Dict[str, float]:
    """A kit trajectory's tolerance capped at the project's: grid times to 1e-6 s, the position floor to 1e-6 m,
    the drift per estimate to the window bound times the contract's estimate interval."""
    if not isinstance(tolerance, Mapping):
        raise ConformanceInputError(f"the kit's {precision} trajectory tolerance is not an object")
    return {"time_s": _bound(tolerance.get("time_s", 0.0), 1e-6, f"{precision} trajectory time_s"),
            "position_m_floor": _bound(tolerance.get("position_m_floor", 0.0), 1e-6,
                                       f"{precision} trajectory position_m_floor"),
            "position_m_per_estimate": _bound(tolerance.get("position_m_per_estimate", 0.0),
                                              bounds["max_abs"] * rules.STEP_SECONDS,
                                              f"{precision} trajectory position_m_per_estimate")}


EDGE_RULES = {"fp32": "scaled", "fp16": "scaled", "int8": "not_judged"}  # the project's, as verify judges them


def window_tolerances(expected: np.ndarray, tolerance: Mapping[str, Any], edge_cases: int,
                      precision: Optional[str] = None, speed: Optional[float] = None) -> np.ndarray:
    """Per-component tolerances ``(M, 2)`` of the golden windows, as verify judges them: ``max_abs`` on the
    stream windows; on the leading ``edge_cases`` windows ``max_abs * (1 + |v_kit|)`` (rule ``scaled``: their
    outputs can be large) or no bound but finiteness (rule ``not_judged``: int8 clips such inputs).

    With `precision` (what the check does), ``max_abs`` is capped at the project's bound (int8's a fraction of
    `speed`) and the edge rule is the project's for that precision, whatever the kit says."""
    if precision is not None:
        max_abs = window_bounds_of(precision, tolerance, speed or rules.MIN_TYPICAL_SPEED)["max_abs"]
        rule = EDGE_RULES[precision]
    else:
        max_abs = float(tolerance["max_abs"])
        rule = tolerance.get("edge_cases", {}).get("rule", "same")
    tol = np.full(expected.shape, max_abs)
    if rule == "scaled":
        tol[:edge_cases] = max_abs * (1.0 + np.abs(expected[:edge_cases]))
    elif rule == "not_judged":
        tol[:edge_cases] = np.inf
    elif rule != "same":
        raise ConformanceInputError(f"unknown edge-case rule {rule!r} in the kit")
    return tol


# ------------------------------------------------------------------------------------------ port outputs
def _as_float(value: Any) -> float:
    """A JSON number as a float; an integer beyond float64's range (a 400-digit one) is +-inf, never an error."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _numbers(rows: Any, width: int, what: str, finite: bool = False) -> np.ndarray:
    """A list of ``width``-number rows as float64 ``(n, width)``; ConformanceInputError naming a bad row.

    Non-finite values (NaN, +-Infinity, integers beyond float64) are kept for the comparison to name, unless
    `finite` (the kit's own numbers), where they make the input unusable."""
    if not isinstance(rows, list):
        raise ConformanceInputError(f"{what}: expected a list of rows, got {type(rows).__name__}")
    out = np.empty((len(rows), width), np.float64)
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != width or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in row):
            raise ConformanceInputError(f"{what}: row {i} is {json.dumps(row)[:60]}, expected {width} numbers")
        out[i] = [_as_float(v) for v in row]
        if finite and not np.isfinite(out[i]).all():
            raise ConformanceInputError(f"{what}: row {i} holds a value that is not a finite number")
    return out


def _precision(name: Any, what: str) -> str:
    if name not in PRECISIONS:
        raise ConformanceInputError(f"{what}: unknown precision {name!r} (expected one of {', '.join(PRECISIONS)})")
    return name


def read_trajectory_rows(path: Path) -> np.ndarray:
    """A kit trajectory file ``t,x,y`` or ``t,x,y,vx,vy`` (header, full-precision rows) as ``(N, 3 or 5)``
    float64."""
    try:
        with open(path, encoding="utf-8-sig") as handle:
            header = [h.strip() for h in handle.readline().split(",")]
        width = len(header)
        if header not in (list(TRAJECTORY_COLUMNS), list(TRAJECTORY_FILE_COLUMNS)):
            raise ValueError(f"header {','.join(header)!r}")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise ConformanceInputError(f"{path}: not a t,x,y[,vx,vy] trajectory ({str(exc).splitlines()[0]})") from None
    if not np.isfinite(data).all():
        raise ConformanceInputError(f"{path}: the kit's trajectory holds a value that is not a finite number")
    return data.reshape(-1, width)


def _read_port_json(path: Path) -> Dict[str, Dict[str, Any]]:
    data = _read_json(path)
    if not isinstance(data, dict) or not (set(SECTIONS) & set(data)):
        raise ConformanceInputError(f"{path}: expected a JSON object with \"windows\" and/or \"trajectory\" (or "
                                    "\"long\", \"inputs\", \"counters\")")
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConformanceInputError(f"{path}: unknown section {unknown[0]!r} (expected {', '.join(SECTIONS)})")
    out: Dict[str, Dict[str, Any]] = {k: {} for k in SECTIONS}
    for section, widths in (("windows", (2,)), ("trajectory", (3, 5)), ("long", (5,))):
        block = data.get(section, {})
        if not isinstance(block, dict):
            raise ConformanceInputError(f"{path}: \"{section}\" must map a precision to its rows")
        for prec, rows in block.items():
            out[section][_precision(prec, f"{path}: {section}")] = _rows_of_widths(
                rows, widths, f"{path}: {section} {prec}")
    inputs = data.get("inputs", {})
    if not isinstance(inputs, dict):
        raise ConformanceInputError(f"{path}: \"inputs\" must map a stream (stream, long) to its windows")
    for source, block in inputs.items():
        if source not in INPUT_SOURCES or not isinstance(block, dict):
            raise ConformanceInputError(f"{path}: inputs {source!r}: expected \"stream\" or \"long\" mapping a "
                                        "trajectory row to its window [6][window]")
        out["inputs"][source] = {_row_key(k, f"{path}: inputs {source}"):
                                 _window_array(v, f"{path}: inputs {source} {k}") for k, v in block.items()}
    counters = data.get("counters", {})
    if not isinstance(counters, dict):
        raise ConformanceInputError(f"{path}: \"counters\" must map a source (samples, events, long) to counts")
    for source, block in counters.items():
        if source not in COUNTER_SOURCES or not isinstance(block, dict):
            raise ConformanceInputError(f"{path}: counters {source!r}: expected one of {', '.join(COUNTER_SOURCES)} "
                                        "mapping a counter's name to an integer")
        for name, value in block.items():
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConformanceInputError(f"{path}: counters {source} {name}: {value!r} is not an integer")
        out["counters"][source] = dict(block)
    return out


def _rows_of_widths(rows: Any, widths: Tuple[int, ...], what: str) -> np.ndarray:
    """Rows of one of `widths` numbers each (the first row decides)."""
    if isinstance(rows, list) and rows and isinstance(rows[0], list) and len(rows[0]) in widths:
        return _numbers(rows, len(rows[0]), what)
    return _numbers(rows, widths[0], what)


def _row_key(key: str, what: str) -> int:
    if not key.isdigit():
        raise ConformanceInputError(f"{what}: {key!r} is not a trajectory row (a 0-based integer)")
    return int(key)


def _window_array(value: Any, what: str) -> np.ndarray:
    """A window [6][window] of numbers as float64."""
    if not isinstance(value, list) or len(value) != 6:
        raise ConformanceInputError(f"{what}: expected 6 channels of samples")
    width = len(value[0]) if isinstance(value[0], list) else -1
    return _numbers(value, width, what)


def _csv_float(text: str, path: Path, line: int) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConformanceInputError(f"{path}: line {line}: {text!r} is not a number") from None


def _read_port_csv(path: Path) -> Dict[str, Dict[str, np.ndarray]]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = [r for r in csv.reader(handle) if r and any(c.strip() for c in r)]
    except OSError as exc:
        raise ConformanceInputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConformanceInputError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise ConformanceInputError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    out: Dict[str, Dict[str, Any]] = {k: {} for k in SECTIONS}
    if header == ["precision", "window", *WINDOW_COLUMNS]:
        section = "windows"
    elif header in (list(TRAJECTORY_COLUMNS), ["precision", *TRAJECTORY_COLUMNS], list(TRAJECTORY_FILE_COLUMNS),
                    ["precision", *TRAJECTORY_FILE_COLUMNS]):
        section = "trajectory"
    else:
        raise ConformanceInputError(f"{path}: header {','.join(header)!r} is neither precision,window,vx,vy nor "
                                    "t,x,y / precision,t,x,y")
    collected: Dict[str, list] = {}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ConformanceInputError(f"{path}: line {line} has {len(row)} fields, the header {len(header)}")
        prec = _precision(row[0].strip(), f"{path}: line {line}") if header[0] == "precision" else "fp32"
        values = [_csv_float(v, path, line) for v in (row[1:] if header[0] == "precision" else row)]
        collected.setdefault(prec, []).append(values)
    for prec, items in collected.items():
        if section == "windows":
            out[section][prec] = _windows_by_index(items, path, prec)
        else:
            out[section][prec] = np.array(items, np.float64).reshape(len(items), -1)
    return out


def _windows_by_index(items: list, path: Path, prec: str) -> np.ndarray:
    """CSV ``window,vx,vy`` rows in window order; each index 0..M-1 exactly once."""
    index = [v[0] for v in items]
    if sorted(index) != list(range(len(items))):
        raise ConformanceInputError(f"{path}: {prec} window indices must be 0..{len(items) - 1}, each once")
    ordered = np.empty((len(items), 2))
    for i, vx, vy in items:
        ordered[int(i)] = (vx, vy)
    return ordered


def read_port_outputs(paths: Sequence) -> Dict[str, Dict[str, np.ndarray]]:
    """What a port produced, from one or more JSON/CSV files: ``{"windows": {prec: (M,2)},
    "trajectory": {prec: (N,3)}}``; a section given twice for one precision is refused."""
    merged: Dict[str, Dict[str, Any]] = {k: {} for k in SECTIONS}
    for raw in paths:
        path = Path(raw)
        if not path.is_file():
            raise ConformanceInputError(f"{path}: no such file")
        with open(path, "rb") as handle:
            start = handle.read(64).lstrip(b"\xef\xbb\xbf \t\r\n")
        parsed = _read_port_json(path) if start[:1] in (b"{", b"[") else _read_port_csv(path)
        for section, block in parsed.items():
            for prec, arr in block.items():
                if prec in merged[section]:
                    raise ConformanceInputError(f"{path}: {section} {prec} given twice")
                merged[section][prec] = arr
    return merged


# ------------------------------------------------------------------------------------------ comparison
def first_exceeding(expected: np.ndarray, got: np.ndarray, tolerance: np.ndarray) -> Optional[Tuple[int, int]]:
    """(row, column) of the first element with ``|got - expected| > tolerance`` or a non-finite ``got`` (also
    where the tolerance is infinite: +-Infinity is never within it), in row order; None when all are within.
    ``tolerance`` broadcasts against the arrays."""
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(got - expected) <= tolerance) | ~np.isfinite(got)
    hits = np.argwhere(bad)
    return (int(hits[0][0]), int(hits[0][1])) if hits.size else None


def _judge(comparison: Comparison, quantity: str, expected: np.ndarray, got: np.ndarray, tolerance: np.ndarray,
           columns: Sequence[str], label=lambda row: "", rows: Optional[np.ndarray] = None) -> None:
    """Compare ``got`` with ``expected`` (same shape, 2-D) within ``tolerance`` (broadcast): record the margin of
    ``quantity`` (the worst |diff| against its tolerance) and, when values are outside, a Difference naming the
    first (``rows`` maps an array row to the row number reported)."""
    expected, got = np.asarray(expected, np.float64), np.asarray(got, np.float64)
    tol = np.broadcast_to(np.asarray(tolerance, np.float64), expected.shape)
    if not expected.size:
        return
    with np.errstate(invalid="ignore"):
        diff = np.abs(got - expected)
        bad = ~(diff <= tol) | ~np.isfinite(got)
        finite = np.isfinite(diff)
        ratio = np.where(tol > 0, diff / np.where(tol > 0, tol, 1.0), np.where(diff > 0, np.inf, 0.0))
    judged = np.isfinite(tol) & finite
    if judged.any():
        r = np.where(judged, ratio, -1.0)
        i = np.unravel_index(int(np.argmax(r)), r.shape)
        comparison.margins[quantity] = {"worst": float(diff[i]), "tolerance": float(tol[i]), "ratio": float(ratio[i]),
                                        "at_row": int(rows[i[0]] if rows is not None else i[0]),
                                        "column": columns[i[1]] if len(i) > 1 else columns[0]}
    hits = np.argwhere(bad)
    if hits.size:
        row, col = (int(hits[0][0]), int(hits[0][1]))
        number = int(rows[row]) if rows is not None else row
        comparison.differences.append(Difference(
            comparison.section, comparison.precision, number, columns[col], float(expected[row, col]),
            float(got[row, col]), float(tol[row, col]), label(number), int(hits.shape[0]), int(expected.size)))


def compare_windows(kit: Mapping[str, Any], precision: str, got: np.ndarray) -> Comparison:
    """The golden windows' vx, vy against the kit's (:func:`window_tolerances`), and int8's spread rule."""
    if precision not in kit["windows"]:
        raise ConformanceInputError(f"windows {precision}: the kit has no {precision} outputs "
                                    f"(it has {', '.join(kit['windows']) or 'none'})")
    expected, tol = kit["windows"][precision], kit["window_tolerance"][precision]
    if got.shape != expected.shape:
        raise ConformanceInputError(f"windows {precision}: {got.shape[0]} windows, the kit has {expected.shape[0]}")
    names = kit["window_names"]
    result = Comparison("windows", precision, int(got.shape[0]))
    _judge(result, "vx/vy", expected, got, tol, WINDOW_COLUMNS, lambda row: names[row] if row < len(names) else "")
    _distribution(result, kit, precision, got)
    return result


def _distribution(result: Comparison, kit: Mapping[str, Any], precision: str, got: np.ndarray) -> None:
    """int8's rule over the stream windows, as verify's: the median and 90th percentile of the per-window error
    within their bounds (a port off by a consistent fraction of the speed passes no per-window maximum test)."""
    bounds = kit.get("window_bounds", {}).get(precision, {})
    n_edge = int(kit.get("edge_cases", 0))
    errors = rules.per_window_errors(got[n_edge:], kit["windows"][precision][n_edge:])
    for key, label, quantile in (("p50_abs", "median", 0.5), ("p90_abs", "90th percentile", 0.9)):
        if key not in bounds or not errors.size:
            continue
        value = float(np.quantile(errors, quantile))
        result.margins[key] = {"worst": value, "tolerance": bounds[key],
                               "ratio": value / bounds[key] if bounds[key] > 0 else math.inf}
        if not value <= bounds[key]:
            result.differences.append(Difference(
                "windows", precision, -1, key, None, value, bounds[key],
                f"{label} per-window |dv| over the {errors.size} stream windows is {value:.3g} m/s "
                f"> {bounds[key]:.3g} (the {precision} bound; e.g. a port at another speed)"))


def trajectory_tolerances(tolerance: Mapping[str, Any], rows: int) -> np.ndarray:
    """Per-row tolerances ``(rows, 3)`` for t, x, y: the time bound, and a position bound that grows by the
    velocity tolerance times the step duration with every estimate (velocity errors add up)."""
    k = np.arange(1, rows + 1, dtype=np.float64)
    position = float(tolerance["position_m_floor"]) + float(tolerance["position_m_per_estimate"]) * k
    return np.stack([np.full(rows, float(tolerance["time_s"])), position, position], axis=1)


def _integration(result: Comparison, got: np.ndarray, step_seconds: float) -> None:
    """Each row's position against the previous row's (the origin 0, 0 before the first) plus the row's own
    reported velocity (rounded to float32, as the model returns it) times the step, in float64."""
    v = got[:, 3:5].astype(np.float32).astype(np.float64)
    previous = np.vstack([[0.0, 0.0], got[:-1, 1:3]])
    _judge(result, "integration x/y", previous + v * step_seconds, got[:, 1:3], INTEGRATION_TOLERANCE_M,
           ("x = x_prev + vx * step / rate", "y = y_prev + vy * step / rate"),
           lambda row: f"t={_num(got[row, 0])} s" if row < got.shape[0] else "")


def _rows_difference(result: Comparison, expected_rows: int, got: np.ndarray, t_of) -> None:
    n = got.shape[0]
    if n < expected_rows:
        result.differences.append(Difference(result.section, result.precision, n, "rows", t_of(n), None, None,
                                             f"t={_num(t_of(n))} s" if t_of(n) is not None else "",
                                             expected_rows - n, expected_rows))
    elif n > expected_rows:
        result.differences.append(Difference(result.section, result.precision, expected_rows, "rows", None,
                                             float(got[expected_rows, 0]), None,
                                             f"t={_num(got[expected_rows, 0])} s", n - expected_rows, expected_rows))


def _step_seconds(kit: Mapping[str, Any]) -> float:
    model = kit["index"].get("model", {})
    return float(model.get("step", rules.CONTRACT_STEP)) / float(model.get("sample_rate_hz", rules.CONTRACT_RATE_HZ))


def compare_trajectory(kit: Mapping[str, Any], precision: str, got: np.ndarray) -> Comparison:
    """The stream's trajectory: t, x, y per row, the row count, the path length; with vx, vy the velocities
    row by row and the integration."""
    if precision not in kit["trajectory"]:
        raise ConformanceInputError(f"trajectory {precision}: the kit has no {precision} trajectory "
                                    f"(it has {', '.join(kit['trajectory']) or 'none'})")
    expected = kit["trajectory"][precision]
    n = min(expected.shape[0], got.shape[0])
    tol = trajectory_tolerances(kit["trajectory_tolerance"][precision], expected.shape[0])
    result = Comparison("trajectory", precision, int(got.shape[0]))
    label = lambda row: f"t={_num(expected[row, 0])} s" if row < expected.shape[0] else ""  # noqa: E731
    _judge(result, "t", expected[:n, :1], got[:n, :1], tol[:n, :1], ("t",), label)
    _judge(result, "x/y", expected[:n, 1:3], got[:n, 1:3], tol[:n, 1:3], ("x", "y"), label)
    if got.shape[1] == 5:
        if expected.shape[1] == 5:
            bound = kit["window_bounds"].get(precision, rules.window_ceilings(precision, kit["speed"]))["max_abs"]
            _judge(result, "vx/vy", expected[:n, 3:5], got[:n, 3:5], bound, WINDOW_COLUMNS, label)
        _integration(result, got, _step_seconds(kit))
    else:
        result.margins["integration"] = {"text": "not checked (give each row's vx, vy)"}
    _rows_difference(result, expected.shape[0], got, lambda row: float(expected[row, 0]))
    if expected.shape[0] == got.shape[0]:
        _path_length(result, precision, expected, got)
    return result


def compare_long(kit: Mapping[str, Any], precision: str, got: np.ndarray) -> Comparison:
    """The long segment: the row count, the time of every checkpoint row, the velocities at its recorded
    windows, and the integration of every row (rows must carry vx, vy)."""
    long = kit.get("long")
    if long is None:
        raise ConformanceInputError("long: the kit has no long segment")
    if got.shape[1] != 5:
        raise ConformanceInputError(f"long {precision}: rows must be [t, x, y, vx, vy]")
    result = Comparison("long", precision, int(got.shape[0]))
    checks = long["checkpoints"]
    rows = checks[:, 0].astype(np.int64)
    have = rows < got.shape[0]
    time_s = float(kit["trajectory_tolerance"].get("fp32", {}).get("time_s", 1e-6))
    _judge(result, "t at checkpoints", checks[have, 1:2], got[rows[have], :1], time_s, ("t",),
           lambda row: "checkpoint", rows=rows[have])
    outputs = long["windows"]["outputs"]
    if precision in outputs:
        picked = np.array(long["windows"]["rows"], np.int64)
        ok = picked < got.shape[0]
        bound = kit["window_bounds"].get(precision, rules.window_ceilings(precision, kit["speed"]))["max_abs"]
        _judge(result, "vx/vy at recorded windows", outputs[precision][ok], got[picked[ok], 3:5], bound,
               WINDOW_COLUMNS, lambda row: "a recorded window", rows=picked[ok])
    _integration(result, got, _step_seconds(kit))
    _rows_difference(result, int(long["rows"]), got, lambda row: None)
    return result


def compare_inputs(kit: Mapping[str, Any], source: str, got: Mapping[int, np.ndarray]) -> Comparison:
    """The windows the port built (trajectory row -> [6][window]) against the reference's, value by value."""
    expected = kit["inputs"].get(source, {})
    if not expected:
        raise ConformanceInputError(f"inputs {source}: the kit records no {source} windows")
    unknown = sorted(set(got) - set(expected))
    if unknown:
        raise ConformanceInputError(f"inputs {source}: the kit has no window for row {unknown[0]} (it has rows "
                                    f"{', '.join(map(str, sorted(expected)))})")
    result = Comparison("inputs", source, len(got))
    worst, first, outside, windows_off, values = None, None, 0, 0, 0
    for row in sorted(got):
        want = expected[row].astype(np.float64)
        have = got[row]
        if have.shape != want.shape:
            raise ConformanceInputError(f"inputs {source} {row}: shape {list(have.shape)}, expected "
                                        f"{list(want.shape)} (channels, samples)")
        tol = INPUT_ULPS * np.spacing(np.abs(expected[row])).astype(np.float64) + INPUT_FLOOR
        with np.errstate(invalid="ignore"):
            diff = np.abs(have - want)
            bad = ~(diff <= tol) | ~np.isfinite(have)
        ratio = np.where(np.isfinite(diff), diff / tol, np.inf)
        c, i = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        if worst is None or ratio[c, i] > worst["ratio"]:
            worst = {"worst": float(diff[c, i]), "tolerance": float(tol[c, i]), "ratio": float(ratio[c, i]),
                     "at_row": int(row), "column": f"channel {c} sample {i}"}
        hits = np.argwhere(bad)
        values += int(want.size)
        if hits.size:
            outside += int(hits.shape[0])
            windows_off += 1
            if first is None:
                c, i = int(hits[0][0]), int(hits[0][1])
                first = (int(row), f"channel {c} sample {i}", float(want[c, i]), float(have[c, i]), float(tol[c, i]))
    if first is not None:  # one line for the check: the first value outside, and how many windows and values are
        result.differences.append(Difference(
            "inputs", source, first[0], first[1], first[2], first[3], first[4],
            f"the window built for this trajectory row; {windows_off} of {len(got)} windows differ", outside, values))
    if worst is not None:
        result.margins["values"] = worst
    return result


def compare_counters(kit: Mapping[str, Any], source: str, got: Mapping[str, int]) -> Comparison:
    """The counters the port reports for `source` against the reference's, each exactly."""
    expected = kit["counters"].get(source)
    if expected is None:
        raise ConformanceInputError(f"counters {source}: the kit has no counters for it")
    unknown = sorted(set(got) - set(expected))
    if unknown:
        raise ConformanceInputError(f"counters {source}: unknown counter {unknown[0]!r} (the kit has "
                                    f"{', '.join(sorted(expected))})")
    result = Comparison("counters", source, len(got))
    wrong = [k for k in got if got[k] != expected[k]]
    for k in wrong:
        result.differences.append(Difference("counters", source, 0, k, float(expected[k]), float(got[k]), 0.0))
    result.margins["counters"] = {"text": f"{len(got) - len(wrong)} of {len(got)} equal"}
    return result


MIN_PATH_M = 1.0  # below this a trajectory's length is noise: its scale is not judged


def path_length(rows: np.ndarray) -> float:
    """The length (m) of a trajectory (N, 3) rows t, x, y: the sum of the steps between its positions."""
    xy = np.asarray(rows, np.float64)[:, 1:3]
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def _path_length(result: Comparison, precision: str, expected: np.ndarray, got: np.ndarray) -> None:
    """A trajectory whose length differs from the kit's by more than the precision's ATE bound (a port at half
    speed stays within a per-row bound that grows with every estimate, not within this)."""
    want, have = path_length(expected), path_length(got)
    if want < MIN_PATH_M:
        return
    change = 100.0 * (have - want) / want
    bound = rules.ATE_CHANGE_PCT[precision]
    result.margins["path length %"] = {"worst": abs(change), "tolerance": bound, "ratio": abs(change) / bound}
    if abs(change) <= bound:
        return
    result.differences.append(Difference(
        "trajectory", precision, -1, "path_length", want, have, bound,
        f"path length {have:.4g} m against the kit's {want:.4g} m: {change:+.2f} % beyond ±{bound:g} % "
        f"(the {precision} ATE bound; e.g. a port at another speed)"))


def check_outputs(kit_path, output_paths: Sequence) -> CheckResult:
    """Compare a port's outputs (files in the port-output format) with the kit; raises ConformanceInputError."""
    kit = load_kit(kit_path)
    port = read_port_outputs(output_paths)
    result = CheckResult(kit=str(kit["dir"]))
    if not any(port[s] for s in SECTIONS):
        raise ConformanceInputError("the outputs hold no window outputs and no trajectory to compare")
    for section, compare, keys in (("windows", compare_windows, PRECISIONS), ("inputs", compare_inputs, INPUT_SOURCES),
                                   ("counters", compare_counters, COUNTER_SOURCES),
                                   ("trajectory", compare_trajectory, PRECISIONS), ("long", compare_long, PRECISIONS)):
        for key in keys:
            if key in port[section]:
                result.comparisons.append(compare(kit, key, port[section][key]))
    pipeline = set(port["trajectory"]) | set(port["long"])
    if pipeline and "fp32" not in pipeline:
        result.advice.append(FP32_ADVICE)
    if pipeline and not port["inputs"]:
        result.advice.append("advice: give the windows the port builds (\"inputs\"): most ports go wrong there "
                             "first, and they are compared value by value whatever the precision")
    return result


# ------------------------------------------------------------------------------------------ command line
def add_check_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``conformance check`` (shared by tinyio-export and ``python -m``)."""
    parser.add_argument("outputs", nargs="+", metavar="OUTPUTS",
                        help="what the port produced: JSON or CSV in the port-output format "
                             "(docs/streaming-contract.md)")
    parser.add_argument("--kit", default=DEFAULT_KIT,
                        help=f"the kit folder (holds {KIT_INDEX}) or the export folder holding it "
                             f"(default {DEFAULT_KIT})")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run_check(args: argparse.Namespace, prog: str = "tinyio-export conformance check") -> int:
    """Run the check for parsed arguments; prints the verdict and returns the exit status (0, 1, 2)."""
    try:
        result = check_outputs(args.kit, args.outputs)
    except ConformanceInputError as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if args.json:
            print(json.dumps({"kit": str(args.kit), "conforms": None, "error": message}))
        print(f"{prog}: error: {message}", file=sys.stderr)
        return EXIT_UNUSABLE
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        for item in result.comparisons:
            n = len(item.differences)
            verdict = "conforms" if item.conforms else f"DIFFERS ({n} check{'s fail' if n > 1 else ' fails'})"
            margins = item.margin_text()
            print(f"{item.section} {item.precision}: {item.rows} rows, {verdict}" + (f"; {margins}" if margins else ""))
        for difference in result.differences:
            print(f"DIFFERS: {difference.message()}")
        for line in result.advice:
            print(line)
        if result.passed:
            print(f"CONFORMS to {result.kit}")
    return EXIT_CONFORMS if result.passed else EXIT_DIFFERS


class _OneLineParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_UNUSABLE, f"{self.prog}: error: {message} (see --help)\n")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m tinyio_runtime.conformance check OUTPUTS [--kit DIR] [--json]`` (no torch needed)."""
    parser = _OneLineParser(prog="python -m tinyio_runtime.conformance",
                            description="Compare a port's outputs with a conformance kit.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_OneLineParser)
    add_check_arguments(sub.add_parser("check", help="compare a port's outputs with the kit"))
    args = parser.parse_args(argv)
    return run_check(args, prog="python -m tinyio_runtime.conformance check")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
