"""The conformance kit written with every export (`tinyio-export conformance check` compares a port with it).

An app developer porting the streaming pipeline (docs/streaming-contract.md) to Kotlin or Swift checks the
port against `DIR/conformance/`:

* `windows.json` (and `windows.npz`): golden input windows, the velocity each exported ONNX precision (fp32,
  fp16, int8) gives on them in ONNX Runtime, and the tolerance a port must meet per precision;
* `stream_events.txt`: a 20 s raw IMU event stream, each sensor on its own jittered clock, with a gap and
  malformed lines, in the Android sensor-log format the runtime reads (`tinyio_runtime.android`);
* `stream_samples.csv`: the same stream as the reader hands it to the reckoner (runtime CSV format), with
  four bad samples added that the reckoner must drop;
* `trajectory_<precision>.csv`: the positions `tinyio_runtime.DeadReckoner` produces from either stream file;
* `kit.json` (index: files, formats, units, tolerances, the reader's and the reckoner's counters) and
  `README.md`.

The comparison itself is torch-free (`tinyio_runtime.conformance`); this module writes the kit from the
exported files.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tinyio_runtime import conformance as rc
from tinyio_runtime.android import read_android_log
from tinyio_runtime.io import write_recording_csv, write_trajectory_csv
from tinyio_runtime.model import load_session, read_model_info, run_windows
from tinyio_runtime.reckoner import DeadReckoner, model_windows

from ..data.check_windows import edge_case_windows
from ..data.simulate import simulate_sequence
from ..util.errors import first_line
from ..util.files import atomic_write
from ..verify_rules import FIXED, INT8_SPEED_FRACTIONS, effective_bounds, typical_speed
from ..writes import is_write_error

# manifest artifact name -> precision, for the ONNX files whose outputs the kit records
ONNX_PRECISIONS = {"onnx": "fp32", "fp16": "fp16", "int8": "int8"}

WINDOWS_JSON, WINDOWS_NPZ = "windows.json", "windows.npz"
EVENTS_NAME, SAMPLES_NAME, README_NAME = "stream_events.txt", "stream_samples.csv", "README.md"
STREAM_WINDOWS = 16  # golden windows taken from the kit's own stream (plus verify's edge cases)

# The raw stream: a simulated walk, sampled at 1 kHz so every millisecond time stamp has its own value
STREAM_SEED = 2026
STREAM_SECONDS = 20.0
STREAM_EPOCH_MS = 1_765_000_000_000  # Unix ms of the first simulated sample (2025-12-06)
GAP_SECONDS = (9.0, 10.2)  # no sensor delivers in [start, end): longer than the reckoner's 0.5 s max gap
# sensor -> (rate Hz, clock offset ms, time-stamp jitter std ms): each sensor on its own clock, as on a phone
SENSOR_CLOCKS = {"TYPE_ACCELEROMETER": (100.0, 0.0, 1.0), "TYPE_GYROSCOPE": (100.0, 3.0, 1.0),
                 "TYPE_GAME_ROTATION_VECTOR": (50.0, 7.0, 2.0)}
VALUE_DIGITS = 9  # significant digits in the event log: float32 sensor values round-trip exactly

# Trajectory bounds: time stamps are grid times (float64 both sides); a position may drift by the
# precision's velocity tolerance over each step it integrates, plus float64 rounding
TIME_TOLERANCE_S = 1e-6
POSITION_FLOOR_M = 1e-6
RECKONER_OPTIONS = {"match_offline": True, "max_gap_s": 0.5, "quat_norm_tol": 0.1, "origin": [0.0, 0.0],
                    "rotor": None}
MACHINE_COUNTERS = ("inference_seconds", "inference_calls")  # timing, not behaviour: left out of the kit


# ------------------------------------------------------------------------------------------ the stream
def _sensor_times(rng: np.random.Generator, rate_hz: float, offset_ms: float, jitter_ms: float,
                  duration_ms: int) -> np.ndarray:
    """Integer millisecond time stamps (relative) of one sensor: a nominal clock plus jitter, increasing."""
    nominal = offset_ms + np.arange(0.0, duration_ms - offset_ms, 1000.0 / rate_hz)
    stamps = np.rint(nominal + rng.normal(0.0, jitter_ms, nominal.shape)).astype(np.int64)
    stamps = np.unique(np.clip(stamps, 0, duration_ms - 1))
    return stamps


def _fmt(values: np.ndarray) -> str:
    return "\t".join(f"{v:.{VALUE_DIGITS}g}" for v in values)


def simulated_event_lines(seed: int = STREAM_SEED, seconds: float = STREAM_SECONDS) -> list[tuple[int, str]]:
    """(Unix ms, log line) of every sensor event of the kit's stream, in time order, the gap left out."""
    sim = simulate_sequence(seed, seconds / 60.0, rate_hz=1000.0)
    gyro, accel, q = sim["gyro_uncalib"], sim["acce"], sim["game_rv"].copy()
    q[q[:, 0] < 0] *= -1.0  # a rotation vector's w is >= 0 (the log carries x, y, z, w)
    duration_ms = sim["ts"].shape[0]
    rng = np.random.default_rng(seed)
    gap = (int(GAP_SECONDS[0] * 1000), int(GAP_SECONDS[1] * 1000))
    lines = []
    for kind, (rate, offset, jitter) in SENSOR_CLOCKS.items():
        for ms in _sensor_times(rng, rate, offset, jitter, duration_ms).tolist():
            if gap[0] <= ms < gap[1]:
                continue
            if kind == "TYPE_GAME_ROTATION_VECTOR":
                text = _fmt(q[ms, [1, 2, 3, 0]])
            else:
                text = _fmt((accel if kind == "TYPE_ACCELEROMETER" else gyro)[ms]) + "\t3"  # accuracy: high
            lines.append((STREAM_EPOCH_MS + ms, f"{STREAM_EPOCH_MS + ms}\t{kind}\t{text}"))
    lines.sort(key=lambda item: item[0])
    return lines


def event_log_text(lines: list[tuple[int, str]]) -> tuple[str, list[dict[str, Any]]]:
    """The event log with the kit's faults put in, and a description of each fault.

    Faults a reader must survive: a gyroscope line with NaN, a game rotation vector that is not a unit
    quaternion (|xyz| > 1), a repeated accelerometer time stamp (the first line counts) and a gyroscope
    line written out of time order.
    """
    body = [text for _, text in lines]
    faults = []

    def line_of(kind: str, nth: int) -> int:
        return [i for i, text in enumerate(body) if text.split("\t")[1] == kind][nth]

    i = line_of("TYPE_GYROSCOPE", 150)
    ms = int(body[i].split("\t")[0]) + 1
    body.insert(i + 1, f"{ms}\tTYPE_GYROSCOPE\t0.0125\tNaN\t-0.031\t3")
    faults.append({"line_time_ms": ms, "fault": "gyroscope y is NaN", "reader": "malformed line, dropped"})
    i = line_of("TYPE_GAME_ROTATION_VECTOR", 300)
    ms = int(body[i].split("\t")[0]) + 1
    body.insert(i + 1, f"{ms}\tTYPE_GAME_ROTATION_VECTOR\t0.8\t0.8\t0.8\t0.5")
    faults.append({"line_time_ms": ms, "fault": "game rotation vector |xyz| = 1.39 (not a unit quaternion)",
                   "reader": "malformed line, dropped"})
    i = line_of("TYPE_ACCELEROMETER", 1200)
    stamp = body[i].split("\t")[0]
    body.insert(i + 1, f"{stamp}\tTYPE_ACCELEROMETER\t0\t0\t0\t3")
    faults.append({"line_time_ms": int(stamp), "fault": "accelerometer time stamp repeated (values 0, 0, 0)",
                   "reader": "the first line of a repeated time stamp is kept"})
    i = line_of("TYPE_GYROSCOPE", 1500)
    moved = body.pop(i)
    body.insert(i + 6, moved)
    faults.append({"line_time_ms": int(moved.split("\t")[0]), "fault": "gyroscope line written 5 lines late",
                   "reader": "each sensor's lines are sorted by time"})
    header = [f"#\tstartTime:{lines[0][0]}", "#\tBrand:tinyio-export\tModel:conformance-kit\tAndroidName:simulated"]
    return "\n".join(header + body + [f"#\tendTime:{lines[-1][0]}"]) + "\n", faults


def with_bad_samples(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                     q: np.ndarray) -> tuple[tuple[np.ndarray, ...], list[dict[str, Any]]]:
    """The reader's samples with four samples the reckoner must drop (and count) added, and their description.

    Dropped samples leave no trace (docs/runtime.md, "Bad input"), so the trajectory is that of the clean samples.
    """
    clean = np.concatenate([t[:, None], gyro, accel, q], axis=1)
    rows = list(clean)
    faults = []
    for at, fault, counter in ((100, "accel x is NaN", "dropped_nonfinite"),
                               (200, "game_rv scaled to norm 1.5", "dropped_bad_quat"),
                               (300, "time stamp repeats the previous sample's", "dropped_time_repeat"),
                               (400, "time stamp 3 ms before the previous sample's", "dropped_time_backwards")):
        bad = clean[at].copy()
        if counter in ("dropped_nonfinite", "dropped_bad_quat"):
            bad[0] = 0.5 * (t[at] + t[at + 1])  # between two good samples: only the value is wrong
        if counter == "dropped_nonfinite":
            bad[4] = np.nan
        elif counter == "dropped_bad_quat":
            bad[7:] *= 1.5
        elif counter == "dropped_time_backwards":
            bad[0] = t[at] - 0.003
        bad[1:4] += 0.5  # different values: a port that kept the sample would move differently
        rows.insert(at + 1 + len(faults), bad)  # right after clean sample `at` (earlier faults shift the list)
        faults.append({"after_sample": at, "t": float(bad[0]), "fault": fault, "reckoner": counter})
    a = np.array(rows)
    return (a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7:11]), faults


def reckon(model_path: Path, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
           q: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """The reference reckoner's estimates (N, 3) rows (t, x, y) and its counters, on arrays of samples."""
    reckoner = DeadReckoner(model_path, match_offline=RECKONER_OPTIONS["match_offline"],
                            max_gap_s=RECKONER_OPTIONS["max_gap_s"], quat_norm_tol=RECKONER_OPTIONS["quat_norm_tol"],
                            origin=RECKONER_OPTIONS["origin"])
    rows = reckoner.push_many(t, gyro, accel, q).reshape(-1, 3)
    stats = {k: v for k, v in reckoner.stats.as_dict().items() if k not in MACHINE_COUNTERS}
    return rows, stats


# ------------------------------------------------------------------------------------------ tolerances
def window_tolerance(precision: str, entry: Mapping[str, Any], speed: float) -> dict[str, Any]:
    """The max |dv| a port's window outputs may have against the kit's, per component, and where it comes from."""
    bounds, notes = effective_bounds(precision, entry.get("tolerance"), speed)
    if precision in FIXED:
        source = (f"tinyio_export/verify_rules.py FIXED['{precision}']['max_abs'] = {FIXED[precision]['max_abs']:g} "
                  f"m/s (the bound verify applies to {entry['path']}), tightened by the manifest entry's "
                  "tolerance.max_abs where that is tighter")
    else:
        source = (f"the manifest entry's tolerance.max_abs for {entry['path']} (1.5 x the largest error measured on "
                  "the file at export), capped by verify_rules' int8 rule max <= "
                  f"{INT8_SPEED_FRACTIONS['max_abs']:g} x the typical speed ({speed:.4g} m/s: the median |v| of the "
                  "fp32 outputs on the kit's stream windows, at least 0.1 m/s)")
    if precision in FIXED:
        edge = {"rule": "scaled", "text": "edge-case windows: |dv| <= max_abs x (1 + |v_kit|) per component (as "
                                          "verify judges them: their outputs can be large)"}
    else:
        edge = {"rule": "not_judged", "text": "edge-case windows: outputs must be finite, values are not judged "
                                              "(as in verify: int8 clips inputs outside its calibration range)"}
    spread = {}
    if precision not in FIXED:  # int8 is judged as verify judges it: the body of the error distribution too
        spread = {"p50_abs": float(bounds["p50_abs"]), "p90_abs": float(bounds["p90_abs"]),
                  "spread_rule": "over the stream windows, the median and 90th percentile of the per-window error "
                                 "max(|dvx|, |dvy|) are within p50_abs and p90_abs (verify_rules' int8 rule)"}
    return {"max_abs": float(bounds["max_abs"]), "unit": "m/s", "applies_to": "each of vx, vy of every stream window",
            **spread, "edge_cases": edge, "source": source, "notes": notes}


def trajectory_tolerance(velocity_max_abs: float, step_seconds: float) -> dict[str, Any]:
    """Per-row bounds of a port's trajectory (tinyio_runtime.conformance.trajectory_tolerances reads them)."""
    return {"time_s": TIME_TOLERANCE_S, "position_m_floor": POSITION_FLOOR_M,
            "position_m_per_estimate": velocity_max_abs * step_seconds,
            "rule": "row k (1-based): |t - t_ref| <= time_s; |x - x_ref|, |y - y_ref| <= position_m_floor + "
                    "k x position_m_per_estimate (the window tolerance x step / rate, added up over the estimates)"}


# ------------------------------------------------------------------------------------------ writing
def _json_floats(values: np.ndarray) -> str:
    """A float32 array as nested JSON lists of shortest round-trip float32 numbers (parse, cast to float32)."""
    arr = np.asarray(values, np.float32)
    if arr.ndim == 1:
        return "[" + ",".join(str(v) for v in arr) + "]"
    return "[" + ",".join(_json_floats(a) for a in arr) + "]"


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def _windows_json(names: list[str], x: np.ndarray, outputs: Mapping[str, Mapping[str, Any]], info: Any,
                  edge_cases: int) -> str:
    """windows.json: names, inputs (M, 6, window; the first `edge_cases` verify's edge cases) and per precision
    the velocities and tolerance."""
    parts = [f'"schema": {rc.KIT_SCHEMA}', f'"shape": {json.dumps(list(x.shape))}',
             f'"channels": {json.dumps(list(info.channels))}',
             '"units": {"inputs": "gyro rad/s, accel m/s^2 incl. gravity, model frame", "velocity": "m/s"}',
             '"layout": "inputs[window][channel][sample], float32 values written as the shortest decimal that '
             'reads back to the same float32 (parse as double, cast to float32)"',
             f'"edge_cases": {edge_cases}', f'"names": {json.dumps(names)}', f'"inputs": {_json_floats(x)}']
    out = []
    for precision, item in outputs.items():
        meta = json.dumps({k: v for k, v in item.items() if k != "velocity"})[1:-1]
        out.append(f'"{precision}": {{{meta}, "velocity": {_json_floats(item["velocity"])}}}')
    parts.append('"outputs": {' + ", ".join(out) + "}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def _golden_windows(rec: Any, info: Any) -> tuple[list[str], np.ndarray, int]:
    """verify's edge-case windows, then evenly spaced windows of the kit's stream (the first after the gap
    too); and how many edge cases lead."""
    edge_names, edge = edge_case_windows(info.window, len(info.channels))
    xs, t_end = model_windows(rec, info.window, info.step, info.sample_rate_hz)
    picks = set(np.linspace(0, xs.shape[0] - 1, STREAM_WINDOWS - 1).round().astype(int).tolist())
    after_gap = np.flatnonzero(t_end > rec.t[0] + GAP_SECONDS[1])
    if after_gap.size:
        picks.add(int(after_gap[0]))
    picks = sorted(picks)
    names = [f"edge case: {n}" for n in edge_names] + [
        f"stream window {i} (trajectory row {i}, ends t={t_end[i]:.3f} s)" for i in picks]
    return names, np.concatenate([edge, xs[picks]]).astype(np.float32), len(edge_names)


def _onnx_entries(manifest: Mapping[str, Any], staging: Path) -> dict[str, dict[str, Any]]:
    """precision -> manifest entry of the exported ONNX files the kit runs (fp32, fp16, int8), fp32 first."""
    found = {}
    for entry in manifest.get("artifacts", []):
        precision = ONNX_PRECISIONS.get(entry.get("name"))
        if precision and (staging / entry["path"]).is_file():
            found[precision] = entry
    return {p: found[p] for p in rc.PRECISIONS if p in found}


def _readme(index: Mapping[str, Any]) -> str:
    lines = ["# TinyIO conformance kit", "",
             "Check a port of the streaming pipeline (docs/streaming-contract.md in tinyio-export) against these "
             "files, then run `tinyio-export conformance check OUTPUTS --kit DIR` (or, without torch, "
             "`python -m tinyio_runtime.conformance check OUTPUTS --kit DIR`). `kit.json` holds every number "
             "below and the counters the reference reckoner reported.", "",
             "| file | format | what |", "|---|---|---|"]
    lines += [f"| `{f['path']}` | {f['format']} | {f['what']} |" for f in index["files"]]
    lines += ["", "Tolerances (windows: per component of every stream window, the edge cases as the last column "
              "says; trajectory: row k may drift by k x the per-estimate bound):", "",
              "| precision | artifact | window max abs (m/s) | trajectory t (s) | position per estimate (m) | "
              "edge-case windows |", "|---|---|---|---|---|---|"]
    for precision, item in index["trajectory"].items():
        tol, window_tol = item["tolerance"], index["windows"]["tolerance"][precision]
        lines.append(f"| {precision} | `{index['artifacts'][precision]['file']}` | {window_tol['max_abs']:.3g} | "
                     f"{tol['time_s']:g} | {tol['position_m_per_estimate']:.3g} | {window_tol['edge_cases']['text']} |")
    return "\n".join(lines) + "\n"


def build_kit(kit_dir: Path, staging: Path, entries: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Write every kit file into `kit_dir` from the exported ONNX files `entries` (precision -> manifest entry)
    in `staging`; returns the index (also written as kit.json)."""
    kit_dir.mkdir()
    fp32_path = staging / entries["fp32"]["path"]
    info = read_model_info(load_session(fp32_path))

    event_text, event_faults = event_log_text(simulated_event_lines())
    _write_text(kit_dir / EVENTS_NAME, event_text)
    rec = read_android_log(kit_dir / EVENTS_NAME)
    samples, sample_faults = with_bad_samples(rec.t, rec.gyro, rec.accel, rec.game_rv)
    atomic_write(kit_dir / SAMPLES_NAME, lambda tmp: write_recording_csv(tmp, *samples))

    names, x, n_edge = _golden_windows(rec, info)
    outputs, trajectories, stats = {}, {}, {}
    for precision, entry in entries.items():
        path = staging / entry["path"]
        session = load_session(path)
        velocity = run_windows(session, x, read_model_info(session), min_batch=2)
        speed = typical_speed(outputs["fp32"]["velocity"][n_edge:] if outputs else velocity[n_edge:])
        tolerance = window_tolerance(precision, entry, speed)
        outputs[precision] = {"artifact": entry["path"], "sha256": entry["sha256"], "tolerance": tolerance,
                              "velocity": velocity}
        rows, stats[precision] = reckon(path, *samples)
        name = f"trajectory_{precision}.csv"
        atomic_write(kit_dir / name, lambda tmp, rows=rows: write_trajectory_csv(tmp, rows[:, 0], rows[:, 1:]))
        trajectories[precision] = {"file": name, "rows": int(rows.shape[0]), "artifact": entry["path"],
                                   "tolerance": trajectory_tolerance(tolerance["max_abs"], info.step_seconds)}
    _write_text(kit_dir / WINDOWS_JSON, _windows_json(names, x, outputs, info, n_edge))
    atomic_write(kit_dir / WINDOWS_NPZ, lambda tmp: _save_npz(tmp, names, x, outputs))
    events_stats = reckon(fp32_path, rec.t, rec.gyro, rec.accel, rec.game_rv)[1]

    index = {
        "schema": rc.KIT_SCHEMA, "kind": "tinyio conformance kit", "contract": "docs/streaming-contract.md",
        "model": {"window": info.window, "step": info.step, "sample_rate_hz": info.sample_rate_hz,
                  "channels": list(info.channels), "frame": info.frame,
                  "input": f"{info.input_name} float32 [batch, 6, {info.window}]",
                  "output": f"{info.output_name} float32 [batch, 2] (vx, vy) m/s", "from": "the fp32 ONNX metadata"},
        "artifacts": {p: {"file": e["path"], "sha256": e["sha256"]} for p, e in entries.items()},
        "windows": {"file": WINDOWS_JSON, "npz": WINDOWS_NPZ, "count": int(x.shape[0]), "edge_cases": n_edge,
                    "from_stream": int(x.shape[0]) - n_edge, "names": names,
                    "expected": "each artifact run in ONNX Runtime on all windows as one batch",
                    "tolerance": {p: o["tolerance"] for p, o in outputs.items()}},
        "stream": {
            "events": {"file": EVENTS_NAME, "seconds": STREAM_SECONDS, "gap_seconds": list(GAP_SECONDS),
                       "clocks": {k: {"rate_hz": r, "offset_ms": o, "jitter_std_ms": j}
                                  for k, (r, o, j) in SENSOR_CLOCKS.items()},
                       "faults": event_faults,
                       "reader": "tinyio_runtime.android.read_android_log",
                       "reader_counts": {"samples": len(rec), "malformed_lines": rec.malformed_rows,
                                         "duplicate_timestamps": rec.meta["duplicate_timestamps"],
                                         "dropped_in_sensor_gaps": rec.meta["dropped_in_sensor_gaps"],
                                         "lines": rec.meta["lines"]},
                       "reckoner_stats_fp32": events_stats},
            "samples": {"file": SAMPLES_NAME, "faults": sample_faults, "reckoner_stats": stats},
            "reckoner": {"class": "tinyio_runtime.DeadReckoner", "options": RECKONER_OPTIONS,
                         "note": "the samples file and the events file give the same trajectory: dropped samples "
                                 "leave no trace"}},
        "trajectory": trajectories,
        "port_outputs": {"json": {"windows": {"<precision>": "[[vx, vy], ...] one row per golden window, in order"},
                                  "trajectory": {"<precision>": "[[t, x, y], ...] one row per estimate"}},
                         "csv": ["precision,window,vx,vy", "t,x,y", "precision,t,x,y"],
                         "check": "tinyio-export conformance check OUTPUTS --kit DIR"},
    }
    index["files"] = _file_list(kit_dir, trajectories)
    _write_text(kit_dir / README_NAME, _readme(index))
    index["files"] = _file_list(kit_dir, trajectories)
    _write_text(kit_dir / rc.KIT_INDEX, json.dumps(index, indent=2) + "\n")
    return index


def _save_npz(path: Path, names: list[str], x: np.ndarray, outputs: Mapping[str, Mapping[str, Any]]) -> None:
    arrays = {"inputs": x, "names": np.array(names)}
    arrays.update({f"velocity_{p}": np.asarray(o["velocity"], np.float32) for p, o in outputs.items()})
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)


def _file_list(kit_dir: Path, trajectories: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Each kit file with its format, content and size (kit.json itself last, without a size)."""
    described = [
        (WINDOWS_JSON, "JSON", "golden input windows [window][channel][sample] (gyro rad/s, accel m/s^2, model "
                               "frame) and per precision the expected (vx, vy) m/s and tolerance"),
        (WINDOWS_NPZ, "numpy .npz", "the same arrays: inputs, names, velocity_<precision>"),
        (EVENTS_NAME, "Android sensor log (tab-separated, Unix ms)",
         "raw IMU events: TYPE_ACCELEROMETER x y z accuracy (m/s^2), TYPE_GYROSCOPE x y z accuracy (rad/s), "
         "TYPE_GAME_ROTATION_VECTOR x y z w; device frame; each sensor on its own clock; a gap, 4 faults"),
        (SAMPLES_NAME, "CSV t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz (s, rad/s, m/s^2, unit quaternion)",
         "the events merged onto the accelerometer clock by the reader, plus 4 bad samples to drop"),
    ] + [(item["file"], "CSV t,x,y (s, m, m)", f"{p} reference reckoner estimates, no origin row")
         for p, item in trajectories.items()] + [
        (README_NAME, "Markdown", "this index for people"),
        (rc.KIT_INDEX, "JSON", "this index for programs: files, model, tolerances, faults, counters")]
    return [{"path": name, "format": fmt, "what": what,
             **({"size_bytes": (kit_dir / name).stat().st_size} if (kit_dir / name).is_file() else {})}
            for name, fmt, what in described]


def write_conformance_kit(staging: Path, manifest: Mapping[str, Any]) -> dict[str, Any]:
    """Write `staging/conformance/` from the exported ONNX files; returns the manifest's `conformance` entry.

    A kit that cannot be written (no fp32 ONNX, or an error) is recorded as not written, with the reason,
    and never fails the export; a full or read-only disk still stops it (as every other write does).
    """
    kit_dir = Path(staging) / rc.KIT_DIRNAME
    entries = _onnx_entries(manifest, Path(staging))
    if "fp32" not in entries:
        return {"written": False, "reason": "no fp32 ONNX artifact was exported (the kit's stream trajectory and "
                                            "model metadata come from it); export with --formats onnx"}
    try:
        index = build_kit(kit_dir, Path(staging), entries)
    except Exception as exc:  # a kit is an extra: its failure is reported, the artifacts stand
        shutil.rmtree(kit_dir, ignore_errors=True)
        if is_write_error(exc):
            raise
        return {"written": False, "reason": first_line(exc, limit=400)}
    return {"written": True, "path": rc.KIT_DIRNAME, "index": f"{rc.KIT_DIRNAME}/{rc.KIT_INDEX}",
            "precisions": list(entries), "windows": index["windows"]["count"],
            "trajectory_rows": {p: t["rows"] for p, t in index["trajectory"].items()},
            "files": [f"{rc.KIT_DIRNAME}/{f['path']}" for f in index["files"]]}
