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
    row: int  # 0-based window index or trajectory row
    column: str  # "vx", "vy", "t", "x", "y", or "rows" for a missing / extra trajectory row
    expected: Optional[float]
    got: Optional[float]
    tolerance: Optional[float]
    label: str = ""  # the golden window's name, or the trajectory row's time

    def message(self) -> str:
        """One line naming the sample, expected vs got and the tolerance."""
        where = f"{self.section} {self.precision}: " + ("window" if self.section == "windows" else "row") \
            + f" {self.row}" + (f" ({self.label})" if self.label else "")
        if self.column == "rows":
            if self.got is None:
                return f"{where}: expected a row, the port has none (it emitted {self.row} rows)"
            return f"{where}: the port has an extra row (the kit has {self.row} rows)"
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


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConformanceInputError(f"{path}: cannot read ({exc.strerror or exc})") from None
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
        expected_windows = {p: _numbers(windows["outputs"][p]["velocity"], 2, f"kit windows {p}")
                            for p in windows["outputs"]}
        n_edge = int(windows.get("edge_cases", 0))
        window_tol = {p: window_tolerances(expected_windows[p], windows["outputs"][p]["tolerance"], n_edge)
                      for p in windows["outputs"]}
        trajectories = {p: read_trajectory_rows(kit_dir / entry["file"]) for p, entry in index["trajectory"].items()}
        trajectory_tol = {p: entry["tolerance"] for p, entry in index["trajectory"].items()}
        names = list(windows["names"])
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, ConformanceInputError):
            raise
        raise ConformanceInputError(f"{kit_dir}: incomplete conformance kit ({type(exc).__name__}: {exc})") from None
    return {"dir": kit_dir, "index": index, "windows": expected_windows, "window_tolerance": window_tol,
            "window_names": names, "trajectory": trajectories, "trajectory_tolerance": trajectory_tol}


def window_tolerances(expected: np.ndarray, tolerance: Mapping[str, Any], edge_cases: int) -> np.ndarray:
    """Per-component tolerances ``(M, 2)`` of the golden windows, as verify judges them: ``max_abs`` on the
    stream windows; on the leading ``edge_cases`` windows ``max_abs * (1 + |v_kit|)`` (rule ``scaled``: their
    outputs can be large) or no bound but finiteness (rule ``not_judged``: int8 clips such inputs)."""
    max_abs = float(tolerance["max_abs"])
    tol = np.full(expected.shape, max_abs)
    rule = tolerance.get("edge_cases", {}).get("rule", "same")
    if rule == "scaled":
        tol[:edge_cases] = max_abs * (1.0 + np.abs(expected[:edge_cases]))
    elif rule == "not_judged":
        tol[:edge_cases] = np.inf
    elif rule != "same":
        raise ConformanceInputError(f"unknown edge-case rule {rule!r} in the kit")
    return tol


# ------------------------------------------------------------------------------------------ port outputs
def _numbers(rows: Any, width: int, what: str) -> np.ndarray:
    """A list of ``width``-number rows as float64 ``(n, width)``; ConformanceInputError naming a bad row."""
    if not isinstance(rows, list):
        raise ConformanceInputError(f"{what}: expected a list of rows, got {type(rows).__name__}")
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != width or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in row):
            raise ConformanceInputError(f"{what}: row {i} is {json.dumps(row)[:60]}, expected {width} numbers")
    return np.array(rows, np.float64).reshape(len(rows), width)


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
    """(row, column) of the first element with ``|got - expected| > tolerance`` or a non-finite ``got``, in row
    order; None when all are within. ``tolerance`` broadcasts against the arrays."""
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(got - expected) <= tolerance)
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
    if hit is None:
        return None
    row, col = hit
    return Difference("windows", precision, row, WINDOW_COLUMNS[col], float(expected[row, col]),
                      float(got[row, col]), float(tol[row, col]),
                      kit["window_names"][row] if row < len(kit["window_names"]) else "")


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
        return None
    if got.shape[0] < expected.shape[0]:
        return Difference("trajectory", precision, n, "rows", float(expected[n, 0]), None, None,
                          f"t={expected[n, 0]:.6f} s")
    return Difference("trajectory", precision, n, "rows", None, float(got[n, 0]), None, f"t={got[n, 0]:.6f} s")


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
