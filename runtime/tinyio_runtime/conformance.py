"""Checking an app's port of the streaming pipeline against a conformance kit (numpy and stdlib only).

Every export writes a kit into ``conformance/`` beside the artifacts (``docs/streaming-contract.md``):
golden input windows with the outputs each exported precision gives on them, a raw IMU event stream, and
the trajectory the reference reckoner produces from it.  A port (Kotlin, Swift, ...) runs the same inputs
on the phone and writes what it got in the *port-output* format below; :func:`check_outputs` compares that
with the kit and names the first sample that differs by more than the kit's tolerance.

Port-output format, JSON (any subset of the sections and precisions)::

    {"windows":    {"fp32": [[vx, vy], ...]},        one row per golden window, in the kit's order (m/s)
     "trajectory": {"fp32": [[t, x, y], ...]}}       one row per estimate the reckoner emitted (s, m, m)

or CSV, recognised by its header: ``precision,window,vx,vy`` (per-window outputs, ``window`` the golden
window's index) or ``t,x,y`` / ``precision,t,x,y`` (a trajectory; ``precision`` defaults to fp32).

Exit status of the command line: 0 conforms, 1 differs (the first differing sample named), 2 unusable input.

What a port is held to: the kit's tolerances, each capped at the project's bound for its precision
(:mod:`tinyio_runtime.rules`: a kit lives in the export folder, so its numbers may tighten a bound, never loosen
it), with the project's edge-case rule per precision; every value must be finite (NaN, +-Infinity or a number
beyond float64 such as a 400-digit integer is a difference, exit 1); int8 windows are also judged as verify judges
int8 files, by the median and 90th percentile of the per-window error; and a trajectory's path length must be within
the precision's ATE bound of the kit's (a port at half speed differs). JSON files may start with a BOM (as CSV
files may); a JSON object that repeats a key is refused (exit 2): which value counts would be the parser's choice.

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
DEFAULT_KIT = "artifacts/" + KIT_DIRNAME  # where `tinyio-export deploy` puts it
EXIT_CONFORMS, EXIT_DIFFERS, EXIT_UNUSABLE = 0, 1, 2


class ConformanceInputError(ValueError):
    """A kit or a port-output file that cannot be used (exit 2, one line)."""


@dataclass(frozen=True)
class Difference:
    """The first sample of a port's output outside the kit's tolerance."""

    section: str  # "windows" or "trajectory"
    precision: str
    row: int  # 0-based window index or trajectory row; -1 for a rule over the whole section
    column: str  # "vx", "vy", "t", "x", "y", "rows" for a missing / extra row, or the rule ("p50", "path_length")
    expected: Optional[float]
    got: Optional[float]
    tolerance: Optional[float]
    label: str = ""  # the golden window's name, or the trajectory row's time; for a section rule, its finding

    def message(self) -> str:
        """One line naming the sample, expected vs got and the tolerance."""
        if self.row < 0:
            return f"{self.section} {self.precision}: {self.label}"
        where = f"{self.section} {self.precision}: " + ("window" if self.section == "windows" else "row") \
            + f" {self.row}" + (f" ({self.label})" if self.label else "")
        if self.column == "rows":
            if self.got is None:
                return f"{where}: expected a row, the port has none (it emitted {self.row} rows)"
            return f"{where}: the port has an extra row (the kit has {self.row} rows)"
        if self.got is not None and not math.isfinite(self.got):
            return f"{where} {self.column}: expected {self.expected:.9g}, got {self.got:.9g} (not a finite number)"
        diff = abs(self.got - self.expected) if self.got is not None and self.expected is not None else math.nan
        return (f"{where} {self.column}: expected {self.expected:.9g}, got {self.got:.9g} "
                f"(|diff| {diff:.3g} > tolerance {self.tolerance:.3g})")


@dataclass
class CheckResult:
    """What was compared (section, precision, rows) and the first difference, if any."""

    kit: str
    compared: List[Dict[str, Any]] = field(default_factory=list)
    difference: Optional[Difference] = None

    @property
    def passed(self) -> bool:
        return self.difference is None

    def to_dict(self) -> Dict[str, Any]:
        return {"kit": self.kit, "conforms": self.passed, "compared": self.compared,
                "first_difference": None if self.difference is None
                else {**asdict(self.difference), "message": self.difference.message()}}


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
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, ConformanceInputError):
            raise
        raise ConformanceInputError(f"{kit_dir}: incomplete conformance kit ({type(exc).__name__}: {exc})") from None
    return {"dir": kit_dir, "index": index, "windows": expected_windows, "window_tolerance": window_tol,
            "window_bounds": window_bounds, "edge_cases": n_edge, "window_names": names,
            "trajectory": trajectories, "trajectory_tolerance": trajectory_tol}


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
    """A kit trajectory file ``t,x,y`` (header, full-precision rows) as ``(N, 3)`` float64."""
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise ConformanceInputError(f"{path}: not a t,x,y trajectory ({str(exc).splitlines()[0]})") from None
    if not np.isfinite(data).all():
        raise ConformanceInputError(f"{path}: the kit's trajectory holds a value that is not a finite number")
    return data.reshape(-1, 3)


def _read_port_json(path: Path) -> Dict[str, Dict[str, np.ndarray]]:
    data = _read_json(path)
    if not isinstance(data, dict) or not ({"windows", "trajectory"} & set(data)):
        raise ConformanceInputError(f"{path}: expected a JSON object with \"windows\" and/or \"trajectory\"")
    out: Dict[str, Dict[str, np.ndarray]] = {"windows": {}, "trajectory": {}}
    for section, width in (("windows", 2), ("trajectory", 3)):
        block = data.get(section, {})
        if not isinstance(block, dict):
            raise ConformanceInputError(f"{path}: \"{section}\" must map a precision to its rows")
        for prec, rows in block.items():
            out[section][_precision(prec, f"{path}: {section}")] = _numbers(rows, width, f"{path}: {section} {prec}")
    return out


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
    out: Dict[str, Dict[str, np.ndarray]] = {"windows": {}, "trajectory": {}}
    if header == ["precision", "window", *WINDOW_COLUMNS]:
        section = "windows"
    elif header in (list(TRAJECTORY_COLUMNS), ["precision", *TRAJECTORY_COLUMNS]):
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
            out[section][prec] = np.array(items, np.float64).reshape(-1, 3)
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
    merged: Dict[str, Dict[str, np.ndarray]] = {"windows": {}, "trajectory": {}}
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


def compare_windows(kit: Mapping[str, Any], precision: str, got: np.ndarray) -> Optional[Difference]:
    """The first golden window whose vx or vy is off by more than its tolerance (:func:`window_tolerances`)."""
    if precision not in kit["windows"]:
        raise ConformanceInputError(f"windows {precision}: the kit has no {precision} outputs "
                                    f"(it has {', '.join(kit['windows']) or 'none'})")
    expected, tol = kit["windows"][precision], kit["window_tolerance"][precision]
    if got.shape != expected.shape:
        raise ConformanceInputError(f"windows {precision}: {got.shape[0]} windows, the kit has {expected.shape[0]}")
    hit = first_exceeding(expected, got, tol)
    if hit is not None:
        row, col = hit
        return Difference("windows", precision, row, WINDOW_COLUMNS[col], float(expected[row, col]),
                          float(got[row, col]), float(tol[row, col]),
                          kit["window_names"][row] if row < len(kit["window_names"]) else "")
    return _distribution_difference(kit, precision, got)


def _distribution_difference(kit: Mapping[str, Any], precision: str, got: np.ndarray) -> Optional[Difference]:
    """int8's rule over the stream windows, as verify's: the median and 90th percentile of the per-window error
    within their bounds (a port off by a consistent fraction of the speed passes no per-window maximum test)."""
    bounds = kit.get("window_bounds", {}).get(precision, {})
    n_edge = int(kit.get("edge_cases", 0))
    errors = rules.per_window_errors(got[n_edge:], kit["windows"][precision][n_edge:])
    for key, label, quantile in (("p50_abs", "median", 0.5), ("p90_abs", "90th percentile", 0.9)):
        if key not in bounds or not errors.size:
            continue
        value = float(np.quantile(errors, quantile))
        if not value <= bounds[key]:
            return Difference("windows", precision, -1, key, None, value, bounds[key],
                              f"{label} per-window |dv| over the {errors.size} stream windows is {value:.3g} m/s "
                              f"> {bounds[key]:.3g} (the {precision} bound; e.g. a port at another speed)")
    return None


def trajectory_tolerances(tolerance: Mapping[str, Any], rows: int) -> np.ndarray:
    """Per-row tolerances ``(rows, 3)`` for t, x, y: the time bound, and a position bound that grows by the
    velocity tolerance times the step duration with every estimate (velocity errors add up)."""
    k = np.arange(1, rows + 1, dtype=np.float64)
    position = float(tolerance["position_m_floor"]) + float(tolerance["position_m_per_estimate"]) * k
    return np.stack([np.full(rows, float(tolerance["time_s"])), position, position], axis=1)


def compare_trajectory(kit: Mapping[str, Any], precision: str, got: np.ndarray) -> Optional[Difference]:
    """The first trajectory row off in t, x or y, else the first missing or extra row."""
    if precision not in kit["trajectory"]:
        raise ConformanceInputError(f"trajectory {precision}: the kit has no {precision} trajectory "
                                    f"(it has {', '.join(kit['trajectory']) or 'none'})")
    expected = kit["trajectory"][precision]
    n = min(expected.shape[0], got.shape[0])
    tol = trajectory_tolerances(kit["trajectory_tolerance"][precision], expected.shape[0])
    hit = first_exceeding(expected[:n], got[:n], tol[:n])
    if hit is not None:
        row, col = hit
        return Difference("trajectory", precision, row, TRAJECTORY_COLUMNS[col], float(expected[row, col]),
                          float(got[row, col]), float(tol[row, col]), f"t={expected[row, 0]:.6f} s")
    if expected.shape[0] == got.shape[0]:
        return _path_length_difference(precision, expected, got)
    if got.shape[0] < expected.shape[0]:
        return Difference("trajectory", precision, n, "rows", float(expected[n, 0]), None, None,
                          f"t={expected[n, 0]:.6f} s")
    return Difference("trajectory", precision, n, "rows", None, float(got[n, 0]), None, f"t={got[n, 0]:.6f} s")


MIN_PATH_M = 1.0  # below this a trajectory's length is noise: its scale is not judged


def path_length(rows: np.ndarray) -> float:
    """The length (m) of a trajectory (N, 3) rows t, x, y: the sum of the steps between its positions."""
    xy = np.asarray(rows, np.float64)[:, 1:3]
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def _path_length_difference(precision: str, expected: np.ndarray, got: np.ndarray) -> Optional[Difference]:
    """A trajectory whose length differs from the kit's by more than the precision's ATE bound (a port at half
    speed stays within a per-row bound that grows with every estimate, not within this)."""
    want, have = path_length(expected), path_length(got)
    if want < MIN_PATH_M:
        return None
    change = 100.0 * (have - want) / want
    bound = rules.ATE_CHANGE_PCT[precision]
    if abs(change) <= bound:
        return None
    return Difference("trajectory", precision, -1, "path_length", want, have, bound,
                      f"path length {have:.4g} m against the kit's {want:.4g} m: {change:+.2f} % beyond ±{bound:g} % "
                      f"(the {precision} ATE bound; e.g. a port at another speed)")


def check_outputs(kit_path, output_paths: Sequence) -> CheckResult:
    """Compare a port's outputs (files in the port-output format) with the kit; raises ConformanceInputError."""
    kit = load_kit(kit_path)
    port = read_port_outputs(output_paths)
    result = CheckResult(kit=str(kit["dir"]))
    if not port["windows"] and not port["trajectory"]:
        raise ConformanceInputError("the outputs hold no window outputs and no trajectory to compare")
    for section, compare in (("windows", compare_windows), ("trajectory", compare_trajectory)):
        for precision in PRECISIONS:
            if precision not in port[section]:
                continue
            got = port[section][precision]
            difference = compare(kit, precision, got)
            result.compared.append({"section": section, "precision": precision, "rows": int(got.shape[0]),
                                    "conforms": difference is None})
            if difference is not None and result.difference is None:
                result.difference = difference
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
        for item in result.compared:
            verdict = "conforms" if item["conforms"] else "DIFFERS"
            print(f"{item['section']} {item['precision']}: {item['rows']} rows, {verdict}")
        print(f"DIFFERS: {result.difference.message()}" if result.difference else f"CONFORMS to {result.kit}")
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
