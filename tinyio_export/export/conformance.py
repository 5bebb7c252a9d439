"""The conformance kit written with every export (`tinyio-export conformance check` compares a port with it).

An app developer porting the streaming pipeline (docs/streaming-contract.md) to Kotlin or Swift checks the
port against `DIR/conformance/`:

* `windows.json` (and `windows.npz`): golden input windows, the velocity each exported ONNX precision (fp32,
  fp16, int8) gives on them in ONNX Runtime, and the tolerance a port must meet per precision;
* `stream_events.txt`: a 20 s raw IMU event stream, each sensor on its own jittered clock, with a gap and
  malformed lines, in the Android sensor-log format the runtime reads (`tinyio_runtime.android`);
* `stream_samples.csv`: the same stream as the reader hands it to the reckoner (runtime CSV format), with
  seven bad samples added that the reckoner must drop (all faults inside the walk, where the model responds);
* `long_segment.json`: a 10-minute segment a port builds from the samples file by a rule (so the kit stays
  small), with its estimate count, checkpoint times, counters and 4 windows: float32 time and positions show there;
* `trajectory_<precision>.csv`: the positions `tinyio_runtime.DeadReckoner` produces from either stream file,
  with the velocity integrated at each row;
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
from tinyio_runtime.io import write_recording_csv
from tinyio_runtime.model import load_session, read_model_info, run_windows
from tinyio_runtime.reckoner import DeadReckoner, ReckonerStats, grid_segments, model_windows, segment_windows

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
LONG_NAME = "long_segment.json"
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
ACCEL_KIND, GYRO_KIND, ROTATION_KIND = "TYPE_ACCELEROMETER", "TYPE_GYROSCOPE", "TYPE_GAME_ROTATION_VECTOR"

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

    Every fault sits inside the walk (where the model's output changes from window to window, so a port that
    mishandles one moves differently): a gyroscope line with NaN, a game rotation vector that is not a unit
    quaternion (|xyz| > 1), an accelerometer line with 2 numbers (wrong number of fields), a repeated
    accelerometer time stamp (the first line counts), a gyroscope line written 5 lines late, a gyroscope and a
    game rotation vector line written 0.2-0.3 s late (sorted in: REORDER_S), lines of other sensor types
    (ignored), and a comment line in the middle of the file.
    """
    body = [text for _, text in lines]
    faults = []

    def line_of(kind: str, nth: int) -> int:
        return [i for i, text in enumerate(body) if text.split("\t")[1] == kind][nth]

    def after(kind: str, nth: int, text_of, fault: str, reader: str) -> None:
        i = line_of(kind, nth)
        ms = int(body[i].split("\t")[0]) + 1
        body.insert(i + 1, text_of(ms))
        faults.append({"line_time_ms": ms, "fault": fault, "reader": reader})

    for kind, nth, moved_by, what in ((GYRO_KIND, 1500, 5, "gyroscope line written 5 lines (about 20 ms) late"),
                                      (GYRO_KIND, 1250, 60, "gyroscope line written 60 lines (about 0.25 s) late"),
                                      (ROTATION_KIND, 700, 45, "game rotation vector line written 45 lines "
                                                                "(about 0.2 s) late")):
        i = line_of(kind, nth)
        moved = body.pop(i)
        body.insert(i + moved_by, moved)
        faults.append({"line_time_ms": int(moved.split("\t")[0]), "fault": what,
                       "reader": "each sensor's lines are sorted by time (it is less than REORDER_S = 2 s late)"})
    after(GYRO_KIND, 650, lambda ms: f"{ms}\t{GYRO_KIND}\t0.0125\tNaN\t-0.031\t3", "gyroscope y is NaN",
          "malformed line, dropped")
    after(ROTATION_KIND, 350, lambda ms: f"{ms}\t{ROTATION_KIND}\t0.8\t0.8\t0.8\t0.5",
          "game rotation vector |xyz| = 1.39 (not a unit quaternion)", "malformed line, dropped")
    after(ACCEL_KIND, 1400, lambda ms: f"{ms}\t{ACCEL_KIND}\t0.5\t9.5", "accelerometer line with 2 numbers",
          "malformed line (wrong number of fields), dropped")
    i = line_of(ACCEL_KIND, 1200)
    stamp = body[i].split("\t")[0]
    body.insert(i + 1, f"{stamp}\t{ACCEL_KIND}\t0\t0\t0\t3")
    faults.append({"line_time_ms": int(stamp), "fault": "accelerometer time stamp repeated (values 0, 0, 0)",
                   "reader": "the first line of a repeated time stamp is kept"})
    for nth in (600, 800, 1600):
        after(ACCEL_KIND, nth, lambda ms: f"{ms}\tTYPE_MAGNETIC_FIELD\t12.5\t-30.25\t-18.0\t3",
              "a TYPE_MAGNETIC_FIELD line", "another sensor type: ignored (counted in lines)")
    after(ACCEL_KIND, 900, lambda ms: f"{ms}\tTYPE_ACCELEROMETER_UNCALIBRATED\t0.1\t9.7\t0.3\t0\t0\t0\t3",
          "a TYPE_ACCELEROMETER_UNCALIBRATED line", "another sensor type: ignored (counted in lines)")
    i = line_of(ACCEL_KIND, 1000)
    body.insert(i + 1, "#\tcomment:a header or comment line in the middle of the file")
    faults.append({"line_time_ms": None, "fault": "a '#' line in the middle of the file",
                   "reader": "a line whose first field starts with '#' is a header or comment: skipped"})
    header = [f"#\tstartTime:{lines[0][0]}", "#\tBrand:tinyio-export\tModel:conformance-kit\tAndroidName:simulated"]
    return "\n".join(header + body + [f"#\tendTime:{lines[-1][0]}"]) + "\n", faults


# (sample index, fault, counter): bad samples put after clean sample `index` of the reader's output, all in the
# walk (the first after 6 s: the kit's walk starts at about 3.5 s), none within a window of the gap
SAMPLE_FAULTS = ((600, "accel x is NaN", "dropped_nonfinite"),
                 (650, "gyro z is +Infinity", "dropped_nonfinite"),
                 (700, "game_rv scaled to norm 1.5", "dropped_bad_quat"),
                 (750, "game_rv all zero", "dropped_bad_quat"),
                 (800, "gyro (3e6, 0, 0) rad/s (norm > 1e6)", "dropped_out_of_range"),
                 (1300, "time stamp repeats the previous sample's", "dropped_time_repeat"),
                 (1400, "time stamp 3 ms before the previous sample's", "dropped_time_backwards"))


def with_bad_samples(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                     q: np.ndarray) -> tuple[tuple[np.ndarray, ...], list[dict[str, Any]]]:
    """The reader's samples with the bad samples of SAMPLE_FAULTS added (each to be dropped and counted), and
    their description.

    Dropped samples leave no trace (docs/runtime.md, "Bad input"), so the trajectory is that of the clean samples.
    """
    clean = np.concatenate([t[:, None], gyro, accel, q], axis=1)
    rows = list(clean)
    faults = []
    for at, fault, counter in SAMPLE_FAULTS:
        bad = clean[at].copy()
        if counter in ("dropped_nonfinite", "dropped_bad_quat", "dropped_out_of_range"):
            bad[0] = 0.5 * (t[at] + t[at + 1])  # between two good samples: only the value is wrong
        if fault.startswith("accel x is NaN"):
            bad[4] = np.nan
        elif fault.startswith("gyro z"):
            bad[3] = np.inf
        elif fault.startswith("game_rv scaled"):
            bad[7:] *= 1.5
        elif fault.startswith("game_rv all zero"):
            bad[7:] = 0.0
        elif counter == "dropped_out_of_range":  # (in the gyro: an absurd accel would sway the runtime CSV reader's
            bad[1:4] = (3e6, 0.0, 0.0)  # test of the accelerometer's sign, conventions.world_vertical, a mean)
        elif counter == "dropped_time_backwards":
            bad[0] = t[at] - 0.003
        if not fault.startswith("gyro"):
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


# ------------------------------------------------------------------------------------------ the long segment
# A segment of LONG_SECONDS without a gap, built from the samples file by a rule a port follows (so the kit
# stays small): rows LONG_SOURCE_S of the stream (after the gap, in the walk, with the bad samples there),
# repeated, each repetition r shifted by r x period. Its relative times reach LONG_SECONDS (float32 time is
# off by up to 3e-5 s there) and its positions hundreds of metres (float32 positions lose 3e-5 m per step).
LONG_SECONDS = 600.0
LONG_SOURCE_S = (10.5, 19.5)  # seconds after the stream's first sample
LONG_SEAM_S = 0.01  # from the last source row of one repetition to the first of the next
LONG_CHECK_EVERY = 100  # trajectory rows between two time checkpoints
LONG_WINDOW_ROWS = 4  # windows of the long segment recorded (the first, two inside, the last)


def long_segment_spec(t: np.ndarray, seconds: float = LONG_SECONDS) -> dict[str, Any]:
    """The rule that builds the long segment from the samples file's times `t` (data rows, 0-based here)."""
    t_start = float(STREAM_EPOCH_MS) / 1000.0
    rows = np.flatnonzero((t >= t_start + LONG_SOURCE_S[0]) & (t <= t_start + LONG_SOURCE_S[1]))
    first, last = int(rows[0]), int(rows[-1])
    span = float(t[last] - t[first])
    period = round(span + LONG_SEAM_S, 3)
    if not (0 < period - span <= 0.5 and np.all(np.diff(t[first:last + 1]) < 0.5)):
        raise ValueError("the long segment's source rows hold a gap")
    return {"source": SAMPLES_NAME, "first_row": first + 1, "last_row": last + 1,
            "repeats": int(np.ceil(seconds / period)), "period_s": period,
            "rule": "for r = 0, 1, ..., repeats - 1 (outer loop) and every data row j from first_row to last_row "
                    "(1-based, the header not counted; inner loop, in file order): the sample of row j with "
                    "t = t_j + r * period_s (float64: r converted to double, multiplied, then added); one "
                    "stream, fed to a fresh reckoner (origin 0, 0)"}


def long_segment_samples(samples: tuple[np.ndarray, ...], spec: Mapping[str, Any]) -> tuple[np.ndarray, ...]:
    """The long segment's samples (t, gyro, accel, q) from the samples file's arrays, by `spec`'s rule."""
    sl = slice(spec["first_row"] - 1, spec["last_row"])
    t, gyro, accel, q = (a[sl] for a in samples)
    shift = np.arange(spec["repeats"], dtype=np.float64)[:, None] * float(spec["period_s"])
    times = (t[None, :] + shift).reshape(-1)
    n = spec["repeats"]
    return times, np.tile(gyro, (n, 1)), np.tile(accel, (n, 1)), np.tile(q, (n, 1))


def long_segment_reference(samples: tuple[np.ndarray, ...], spec: Mapping[str, Any],
                           info: Any) -> tuple[dict[str, Any], np.ndarray, list[int]]:
    """What the reference pipeline gives on the long segment without running the model on all of it: its
    estimate count, the time of every LONG_CHECK_EVERY-th row (and the last), the counters, and the windows
    of LONG_WINDOW_ROWS rows (to run each precision on)."""
    stats = ReckonerStats()
    segments = list(grid_segments(*long_segment_samples(samples, spec), info.sample_rate_hz, stats=stats))
    if len(segments) != 1:
        raise ValueError(f"the long segment has {len(segments)} segments, expected one")
    tg, features = segments[0]
    ends = np.arange(info.window - 1, tg.shape[0], info.step)
    checks = sorted(set(range(0, ends.shape[0], LONG_CHECK_EVERY)) | {ends.shape[0] - 1})
    picks = sorted(set(np.linspace(0, ends.shape[0] - 1, LONG_WINDOW_ROWS).round().astype(int).tolist()))
    f32 = features.astype(np.float32)
    x = np.stack([f32[e - info.window + 1:e + 1].T for e in ends[picks]])
    counters = {k: v for k, v in stats.as_dict().items() if k in LONG_COUNTERS}
    counters["windows"] = int(ends.shape[0])
    return {"rows": int(ends.shape[0]), "seconds": float(tg[-1] - tg[0]),
            "checkpoints": [[int(r), float(tg[ends[r]])] for r in checks], "counters": counters}, x, picks


# the reckoner's counters a port counts too (timing and internals left out); the long segment's exclude what
# needs the model's outputs (its windows are counted instead)
RECKONER_COUNTERS = ("samples_in", "samples_accepted", "dropped_nonfinite", "dropped_out_of_range",
                     "dropped_bad_quat", "dropped_time_repeat", "dropped_time_backwards", "quat_renormalized", "gaps",
                     "segments", "resampled", "inferences", "nonfinite_velocity", "estimates")
LONG_COUNTERS = RECKONER_COUNTERS[:-3]


def _counters(stats: Mapping[str, Any]) -> dict[str, int]:
    return {k: int(stats[k]) for k in RECKONER_COUNTERS}


# ------------------------------------------------------------------------------------------ tolerances
# A port runs the very file the kit names (the int8 export is deterministic per checkpoint: the search's activation
# type is fixed, not timed), so what may differ is only the runtime's arithmetic. The fp16 and int8 bounds are
# set when the kit is built, from the largest difference between ONNX Runtime configurations running that very file
# on the kit's windows (NOISE_CONFIGS: each window alone, 2 threads, graph optimisation off: for int8 Q/DQ around
# float convolutions instead of fused QLinearConv), per rule (int8: median, 90th percentile and maximum of the
# per-window error), times NOISE_MARGIN, at least NOISE_FLOOR: tight enough that another fp16 / int8 file of the
# same checkpoint (other layers kept in float, other calibration windows or activation type, the fp32 file) fails.
# Measured on the bundled checkpoint (docs/streaming-contract.md, Tolerances): int8 unfused vs fused p50 0.0139,
# p90 0.0488, max 0.126 m/s; other int8 files p50 >= 0.106, p90 >= 0.175; the fp32 file p50 0.037, p90 0.075.
# fp32 keeps the project's bound (1e-4 m/s: other fp32 runtimes, LiteRT, are judged by it).
# `tinyio-export conformance noise DIR` prints the figures of an export (docs/streaming-contract.md, Tolerances).
NOISE_MARGIN = 2.0
NOISE_FLOOR = {"fp16": 1e-6, "int8": 1e-5}  # m/s


def window_tolerance(precision: str, entry: Mapping[str, Any], speed: float,
                     noise: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The max |dv| a port's window outputs may have against the kit's, per component, and where it comes from;
    `noise` (runtime_noise_of: the measured runtime noise of the file) tightens fp16's and int8's."""
    bounds, notes = effective_bounds(precision, entry.get("tolerance"), speed)
    runtime = {}
    if precision in NOISE_FLOOR and noise is not None:
        for key in [k for k in bounds if k in noise["worst"]]:
            runtime[key] = float(f"{max(NOISE_MARGIN * noise['worst'][key], NOISE_FLOOR[precision]):.3g}")
            bounds[key] = min(float(bounds[key]), runtime[key])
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
    measured = {}
    if runtime:
        told = ", ".join(f"{k} {runtime[k]:.3g}" for k in runtime)
        source += (f"; at most {told} m/s: {NOISE_MARGIN:g} x the worst figure measured when the kit was built "
                   f"between ONNX Runtime configurations running this very file on {noise['windows']} windows "
                   f"({', '.join(f'{k} {v:.3g}' for k, v in noise['worst'].items())}), at least "
                   f"{NOISE_FLOOR[precision]:g} (a port runs the file the kit names; another file of the checkpoint "
                   "fails)")
        measured = {"runtime_noise": dict(noise)}
    return {"max_abs": float(bounds["max_abs"]), "unit": "m/s", "applies_to": "each of vx, vy of every stream window",
            **spread, "edge_cases": edge, "source": source, "notes": notes, **measured}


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
                  edge_cases: int, stream_rows: list[int]) -> str:
    """windows.json: names, inputs (M, 6, window; the first `edge_cases` verify's edge cases) and per precision
    the velocities and tolerance."""
    parts = [f'"schema": {rc.KIT_SCHEMA}', f'"shape": {json.dumps(list(x.shape))}',
             f'"channels": {json.dumps(list(info.channels))}',
             '"units": {"inputs": "gyro rad/s, accel m/s^2 incl. gravity, model frame", "velocity": "m/s"}',
             '"layout": "inputs[window][channel][sample], float32 values written as the shortest decimal that '
             'reads back to the same float32 (parse as double, cast to float32)"',
             f'"edge_cases": {edge_cases}', f'"names": {json.dumps(names)}',
             f'"stream_rows": {json.dumps(stream_rows)}', f'"inputs": {_json_floats(x)}']
    out = []
    for precision, item in outputs.items():
        meta = json.dumps({k: v for k, v in item.items() if k != "velocity"})[1:-1]
        out.append(f'"{precision}": {{{meta}, "velocity": {_json_floats(item["velocity"])}}}')
    parts.append('"outputs": {' + ", ".join(out) + "}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def _golden_windows(rec: Any, info: Any) -> tuple[list[str], np.ndarray, int, list[int]]:
    """verify's edge-case windows, then evenly spaced windows of the kit's stream (the first after the gap
    too); how many edge cases lead; and the trajectory row of each stream window."""
    edge_names, edge = edge_case_windows(info.window, len(info.channels))
    xs, t_end = model_windows(rec, info.window, info.step, info.sample_rate_hz)
    picks = set(np.linspace(0, xs.shape[0] - 1, STREAM_WINDOWS - 1).round().astype(int).tolist())
    after_gap = np.flatnonzero(t_end > rec.t[0] + GAP_SECONDS[1])
    if after_gap.size:
        picks.add(int(after_gap[0]))
    picks = sorted(picks)
    names = [f"edge case: {n}" for n in edge_names] + [
        f"stream window {i} (trajectory row {i}, ends t={t_end[i]:.3f} s)" for i in picks]
    return names, np.concatenate([edge, xs[picks]]).astype(np.float32), len(edge_names), picks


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


def _write_rows(path: Path, header: str, rows: np.ndarray) -> None:
    atomic_write(path, lambda tmp: np.savetxt(tmp, np.asarray(rows, np.float64), delimiter=",", header=header,
                                              comments="", fmt="%.17g"))


def _stream_velocities(session: Any, info: Any, samples: tuple[np.ndarray, ...]) -> np.ndarray:
    """The (vx, vy) of every stream window, in trajectory order: what the reckoner integrates, row by row."""
    x, _ = segment_windows(grid_segments(*samples, info.sample_rate_hz), info.window, info.step)
    return run_windows(session, x, info, min_batch=2)


def build_kit(kit_dir: Path, staging: Path, entries: Mapping[str, Mapping[str, Any]],
              long_seconds: float = LONG_SECONDS) -> dict[str, Any]:
    """Write every kit file into `kit_dir` from the exported ONNX files `entries` (precision -> manifest entry)
    in `staging`; returns the index (also written as kit.json). `long_seconds`: the long segment's length."""
    kit_dir.mkdir()
    fp32_path = staging / entries["fp32"]["path"]
    info = read_model_info(load_session(fp32_path))

    event_text, event_faults = event_log_text(simulated_event_lines())
    _write_text(kit_dir / EVENTS_NAME, event_text)
    rec = read_android_log(kit_dir / EVENTS_NAME)
    samples, sample_faults = with_bad_samples(rec.t, rec.gyro, rec.accel, rec.game_rv)
    atomic_write(kit_dir / SAMPLES_NAME, lambda tmp: write_recording_csv(tmp, *samples))
    long_spec = long_segment_spec(samples[0], long_seconds)
    long_ref, long_x, long_rows = long_segment_reference(samples, long_spec, info)

    names, x, n_edge, stream_rows = _golden_windows(rec, info)
    x_noise = noise_windows(samples, info, x, long_x)
    outputs, trajectories, stats, long_outputs = {}, {}, {}, {}
    for precision, entry in entries.items():
        path = staging / entry["path"]
        session = load_session(path)
        velocity = run_windows(session, x, read_model_info(session), min_batch=2)
        speed = typical_speed(outputs["fp32"]["velocity"][n_edge:] if outputs else velocity[n_edge:])
        noise = None
        if precision in NOISE_FLOOR:
            judged = x_noise if rc.EDGE_RULES[precision] == "scaled" else x_noise[n_edge:]  # int8's edges: not judged
            reference = run_windows(session, judged, info, min_batch=2).astype(np.float64)
            noise = runtime_noise_of(path, judged, info, reference, n_edge if judged is x_noise else 0)
        tolerance = window_tolerance(precision, entry, speed, noise)
        outputs[precision] = {"artifact": entry["path"], "sha256": entry["sha256"], "tolerance": tolerance,
                              "velocity": velocity}
        long_outputs[precision] = run_windows(session, long_x, info, min_batch=2).tolist()
        rows, reckoner_stats = reckon(path, *samples)
        stats[precision] = _counters(reckoner_stats)
        v = _stream_velocities(session, info, samples)
        if v.shape[0] != rows.shape[0] or not np.array_equal(
                np.add.accumulate(np.vstack([[0.0, 0.0], v.astype(np.float64) * info.step_seconds]))[1:], rows[:, 1:]):
            raise ValueError(f"{precision}: the stream windows' outputs do not add up to the reckoner's positions")
        name = f"trajectory_{precision}.csv"
        _write_rows(kit_dir / name, ",".join(rc.TRAJECTORY_FILE_COLUMNS), np.column_stack([rows, v]))
        trajectories[precision] = {"file": name, "rows": int(rows.shape[0]), "artifact": entry["path"],
                                   "columns": list(rc.TRAJECTORY_FILE_COLUMNS),
                                   "tolerance": trajectory_tolerance(tolerance["max_abs"], info.step_seconds)}
    _write_text(kit_dir / WINDOWS_JSON, _windows_json(names, x, outputs, info, n_edge, stream_rows))
    atomic_write(kit_dir / WINDOWS_NPZ, lambda tmp: _save_npz(tmp, names, x, outputs))
    events_rows, events_stats = reckon(fp32_path, rec.t, rec.gyro, rec.accel, rec.game_rv)
    long_index = {**long_spec, **long_ref, "file": LONG_NAME,
                  "windows": {"rows": long_rows, "inputs_in": LONG_NAME, "outputs": long_outputs}}
    _write_text(kit_dir / LONG_NAME, _long_json(long_index, long_x))
    reader_counts = {"samples": len(rec), "malformed_lines": rec.malformed_rows,
                     "duplicate_timestamps": rec.meta["duplicate_timestamps"],
                     "dropped_in_sensor_gaps": rec.meta["dropped_in_sensor_gaps"],
                     "late_lines": rec.meta.get("late_lines", {}), "lines": rec.meta["lines"]}

    index = {
        "schema": rc.KIT_SCHEMA, "kind": "tinyio conformance kit", "contract": "docs/streaming-contract.md",
        "model": {"window": info.window, "step": info.step, "sample_rate_hz": info.sample_rate_hz,
                  "channels": list(info.channels), "frame": info.frame,
                  "input": f"{info.input_name} float32 [batch, 6, {info.window}]",
                  "output": f"{info.output_name} float32 [batch, 2] (vx, vy) m/s", "from": "the fp32 ONNX metadata"},
        "artifacts": {p: {"file": e["path"], "sha256": e["sha256"]} for p, e in entries.items()},
        "windows": {"file": WINDOWS_JSON, "npz": WINDOWS_NPZ, "count": int(x.shape[0]), "edge_cases": n_edge,
                    "from_stream": int(x.shape[0]) - n_edge, "names": names, "stream_rows": stream_rows,
                    "expected": "each artifact run in ONNX Runtime on all windows as one batch",
                    "tolerance": {p: o["tolerance"] for p, o in outputs.items()},
                    "inputs_tolerance": rc.INPUT_TOLERANCE_TEXT},
        "stream": {
            "events": {"file": EVENTS_NAME, "seconds": STREAM_SECONDS, "gap_seconds": list(GAP_SECONDS),
                       "clocks": {k: {"rate_hz": r, "offset_ms": o, "jitter_std_ms": j}
                                  for k, (r, o, j) in SENSOR_CLOCKS.items()},
                       "faults": event_faults,
                       "reader": "tinyio_runtime.android.read_android_log",
                       "reader_counts": reader_counts,
                       "reckoner_stats_fp32": _counters(events_stats),
                       "counters": {**_counters(events_stats), **rc.reader_counters(reader_counts)}},
            "samples": {"file": SAMPLES_NAME, "faults": sample_faults, "reckoner_stats": stats,
                        "counters": stats["fp32"]},
            "reckoner": {"class": "tinyio_runtime.DeadReckoner", "options": RECKONER_OPTIONS,
                         "note": "the samples file and the events file give the same trajectory: dropped samples "
                                 "leave no trace"}},
        "trajectory": trajectories,
        "long": {k: v for k, v in long_index.items() if k != "windows"} | {
            "windows": {"rows": long_rows, "file": LONG_NAME}},
        "port_outputs": {"json": {"windows": {"<precision>": "[[vx, vy], ...] one row per golden window, in order"},
                                  "trajectory": {"<precision>": "[[t, x, y, vx, vy], ...] one row per estimate of "
                                                                "the stream (vx, vy optional)"},
                                  "long": {"<precision>": "[[t, x, y, vx, vy], ...] one row per estimate of the "
                                                          "long segment"},
                                  "inputs": {"stream": {"<row>": "[6][window] the window built for that row"},
                                             "long": {"<row>": "[6][window]"}},
                                  "counters": {"samples": {"<name>": "count"}, "events": {"<name>": "count"},
                                               "long": {"<name>": "count"}}},
                         "csv": ["precision,window,vx,vy", "t,x,y", "precision,t,x,y"],
                         "check": "tinyio-export conformance check OUTPUTS --kit DIR"},
    }
    if not np.array_equal(events_rows, np.loadtxt(kit_dir / trajectories["fp32"]["file"], delimiter=",",
                                                  skiprows=1, ndmin=2)[:, :3]):
        raise ValueError("the events file and the samples file give different trajectories")
    index["files"] = _file_list(kit_dir, trajectories)
    _write_text(kit_dir / README_NAME, _readme(index))
    index["files"] = _file_list(kit_dir, trajectories)
    _write_text(kit_dir / rc.KIT_INDEX, json.dumps(index, indent=2) + "\n")
    return index


def _long_json(index: Mapping[str, Any], x: np.ndarray) -> str:
    """long_segment.json: the rule, the counts, the checkpoints and the recorded windows (inputs as in
    windows.json, float32 shortest decimals)."""
    body = json.dumps(dict(index), indent=1)
    return body[:-2] + f',\n "inputs": {_json_floats(x)}\n}}\n'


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
        (LONG_NAME, "JSON", "the long segment: the rule that builds it from stream_samples.csv, its estimate count, "
                            "the time of every 100th row, its counters, 4 of its windows and their outputs"),
    ] + [(item["file"], "CSV t,x,y,vx,vy (s, m, m, m/s, m/s)",
          f"{p} reference reckoner estimates, no origin row, with the velocity integrated at each")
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


# ------------------------------------------------------------------------------------------ runtime noise
NOISE_CONFIGS = (("each window alone", 1, True, 1), ("2 threads", 2, True, 0), ("optimisation off", 1, False, 0))


def runtime_noise_of(path: Path, x: np.ndarray, info: Any, reference: np.ndarray, n_edge: int) -> dict[str, Any]:
    """How far ONNX Runtime configurations (NOISE_CONFIGS) running `path` on windows `x` are from `reference` (its
    outputs in one batch, 1 thread, optimised): per configuration the median, 90th percentile and maximum of the
    per-window error max(|dvx|, |dvy|) (m/s), and the worst of each over the configurations. The first `n_edge`
    windows (edge cases) count only in the maximum, as |dv| / (1 + |v|) (as they are judged)."""
    import onnxruntime as ort

    from tinyio_runtime.model import session_options

    scale = np.ones(reference.shape)
    scale[:n_edge] = 1.0 + np.abs(reference[:n_edge])
    figures = {}
    for name, threads, optimize, batch in NOISE_CONFIGS:
        session = ort.InferenceSession(str(path), sess_options=session_options(threads, optimize=optimize),
                                       providers=["CPUExecutionProvider"])
        got = run_windows(session, x, info, max_batch=batch or None, min_batch=batch or 2).astype(np.float64)
        error = (np.abs(got - reference) / scale).max(axis=1)
        body = error[n_edge:]
        figures[name] = {"p50_abs": float(np.median(body)), "p90_abs": float(np.quantile(body, 0.9)),
                         "max_abs": float(error.max())}
    worst = {key: max(f[key] for f in figures.values()) for key in ("p50_abs", "p90_abs", "max_abs")}
    return {"windows": int(x.shape[0]), "configurations": figures, "worst": worst}


def noise_windows(samples: tuple[np.ndarray, ...], info: Any, golden: np.ndarray, long_x: np.ndarray) -> np.ndarray:
    """The windows runtime noise is measured on: the golden ones (edge cases first), every stream window, the long
    segment's recorded ones."""
    stream, _ = segment_windows(grid_segments(*samples, info.sample_rate_hz), info.window, info.step)
    return np.concatenate([golden, stream, long_x]).astype(np.float32)


def runtime_noise(export_dir: Path) -> dict[str, dict[str, Any]]:
    """The runtime noise of each precision's file of an export folder's kit (what `tinyio-export conformance noise
    DIR` prints), and the bound the kit holds for it."""
    kit_dir = rc.find_kit(export_dir)
    index = json.loads((kit_dir / rc.KIT_INDEX).read_text())
    folder = kit_dir.parent
    windows = json.loads((kit_dir / WINDOWS_JSON).read_text())
    n_edge = int(windows["edge_cases"])
    golden = np.asarray(windows["inputs"], np.float64).astype(np.float32)
    samples = read_recording_arrays(kit_dir / SAMPLES_NAME)
    info = read_model_info(load_session(folder / index["artifacts"]["fp32"]["file"]))
    long_x = np.asarray(json.loads((kit_dir / LONG_NAME).read_text())["inputs"], np.float64).astype(np.float32)
    x = noise_windows(samples, info, golden, long_x)
    out = {}
    for precision, artifact in index["artifacts"].items():
        path = folder / artifact["file"]
        judged = x if rc.EDGE_RULES[precision] == "scaled" else x[n_edge:]  # int8's edge cases are not judged
        reference = run_windows(load_session(path), judged, info, min_batch=2).astype(np.float64)
        out[precision] = {**runtime_noise_of(path, judged, info, reference, n_edge if judged is x else 0),
                          "bound": {k: v for k, v in index["windows"]["tolerance"][precision].items()
                                    if k in ("p50_abs", "p90_abs", "max_abs")}}
    return out


def read_recording_arrays(path: Path) -> tuple[np.ndarray, ...]:
    """The samples file's (t, gyro, accel, q) arrays."""
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7:11]
