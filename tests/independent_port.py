"""A port of the streaming pipeline written from docs/streaming-contract.md alone: numpy and onnxruntime, nothing
of tinyio_runtime or tinyio_export (a Kotlin or Swift port does what this does, step by step, with the
contract's section numbers in the comments).

It reads the kit's files (stream_events.txt, stream_samples.csv, long_segment.json, the ONNX files), runs the
pipeline and writes the port-output JSON `tinyio-export conformance check` reads. `bug` injects one of the
porting bugs of issue 22 (BUGS), each a one-line change of the correct port, for the tests that prove the kit
catches them.
"""
from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import onnxruntime as ort

BUGS = ("swap_gyro_accel", "countdown_late", "window_before_newest", "positions_float32", "time_float32",
        "quat_w_last", "timestamps_ms", "no_resampling", "nan_held")

MAX_GAP_S = 0.5  # §4
QUAT_NORM_TOL = 0.1  # §4
MAX_NORM_SQ = 1e12  # §4: gx^2 + ... + az^2 above this is out of range
RENORM_EPS = 1e-6  # §4 quat_renormalized
SENSOR_GAP_S = 0.5  # §3.5
SLERP_DOT = 0.9995  # §5
SNAP_INTERVALS = 0.001  # §5: snap = 0.001 / rate


# ------------------------------------------------------------------------------------------ §7 the model
class Model:
    def __init__(self, path: Path):
        self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        self.window = int(meta["tinyio.window"])
        self.step = int(meta["tinyio.step"])
        self.rate = float(meta["tinyio.sample_rate_hz"])
        assert meta["tinyio.channels"] == "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z"
        assert meta["tinyio.frame"] == "gravity_aligned_game_rv"
        self.input = self.session.get_inputs()[0].name  # "imu"
        self.output = self.session.get_outputs()[0].name  # "velocity"

    def run(self, x: np.ndarray) -> np.ndarray:
        """Windows (M, 6, W) float32 -> (M, 2) float32, in batches (a window alone gives the same within noise)."""
        out = np.zeros((x.shape[0], 2), np.float32)
        for i in range(0, x.shape[0], 512):
            xb = x[i:i + 512]
            if xb.shape[0] == 1:  # §7: batches of 1 and of 2 differ by about 1 ulp; either is within tolerance
                xb = np.concatenate([xb, np.zeros_like(xb)])
            out[i:i + 512] = self.session.run([self.output], {self.input: xb})[0][:min(512, x.shape[0] - i)]
        return out


# ------------------------------------------------------------------------------------------ §3 merging events
def rotation_vector_to_quat(v: np.ndarray) -> np.ndarray:
    """§1: x, y, z and a 4th number (w or accuracy; NaN when absent) -> unit (w, x, y, z)."""
    xyz = v[:, :3]
    ss = np.sum(xyz * xyz, axis=1)
    w = np.sqrt(np.maximum(0.0, 1.0 - ss))
    fourth = v[:, 3]
    is_w = np.abs(ss + fourth * fourth - 1.0) <= 1e-3
    w = np.where(is_w, fourth, w)
    q = np.column_stack([w, xyz])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def read_events(path: Path) -> tuple[tuple[np.ndarray, ...], dict[str, int]]:
    """§3: the Android sensor log -> samples (t, gyro, accel, q) on the accelerometer's time stamps, and the
    reader's counters."""
    counts = {"malformed_lines": 0, "duplicate_lines": 0, "dropped_in_sensor_gaps": 0, "late_lines": 0}
    fields = {"TYPE_ACCELEROMETER": (3, 4), "TYPE_GYROSCOPE": (3, 4), "TYPE_GAME_ROTATION_VECTOR": (3, 4, 5)}
    streams = {k: ([], []) for k in fields}
    for line in path.read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue  # §3.1 header / comment lines
        if len(parts) < 2 or not parts[0].isdigit() or not parts[1].startswith("TYPE_"):
            counts["malformed_lines"] += 1
            continue
        kind = parts[1]
        if kind not in fields:
            continue  # another sensor type: ignored
        if len(parts) - 2 not in fields[kind]:
            counts["malformed_lines"] += 1
            continue
        try:
            values = [float(p) for p in parts[2:]]
        except ValueError:
            counts["malformed_lines"] += 1
            continue
        if not all(math.isfinite(v) and abs(v) <= 1e6 for v in values) or len(parts[0]) > 19:
            counts["malformed_lines"] += 1
            continue
        if kind == "TYPE_GAME_ROTATION_VECTOR" and values[0] ** 2 + values[1] ** 2 + values[2] ** 2 > 1.01:
            counts["malformed_lines"] += 1
            continue
        width = 4 if kind == "TYPE_GAME_ROTATION_VECTOR" else 3
        streams[kind][0].append(int(parts[0]) / 1000.0)  # §2: Unix ms -> s
        streams[kind][1].append((values + [math.nan] * width)[:width])

    def sorted_unique(kind):  # §3.2
        t, v = np.array(streams[kind][0]), np.array(streams[kind][1], np.float64)
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        keep = np.ones(t.shape[0], bool)
        keep[1:] = t[1:] != t[:-1]
        counts["duplicate_lines"] += int(np.count_nonzero(~keep))
        return t[keep], v[keep]

    ta, acc = sorted_unique("TYPE_ACCELEROMETER")
    tg, gyr = sorted_unique("TYPE_GYROSCOPE")
    tq, rv = sorted_unique("TYPE_GAME_ROTATION_VECTOR")
    quat = rotation_vector_to_quat(rv)
    inside = (ta >= max(tg[0], tq[0])) & (ta <= min(tg[-1], tq[-1]))  # §3.3
    ta, acc = ta[inside], acc[inside]
    ok = np.ones(ta.shape[0], bool)

    def bracket(ts):  # §3.4
        hi = np.clip(np.searchsorted(ts, ta, side="left"), 1, ts.shape[0] - 1)
        lo = hi - 1
        u = np.clip((ta - ts[lo]) / (ts[hi] - ts[lo]), 0.0, 1.0)
        ok[:] &= (ts[hi] - ts[lo]) <= SENSOR_GAP_S  # §3.5
        return lo, hi, u

    lo, hi, u = bracket(tg)
    gyro = gyr[lo] + u[:, None] * (gyr[hi] - gyr[lo])
    lo, hi, u = bracket(tq)
    q = slerp(quat[lo], quat[hi], u)
    counts["dropped_in_sensor_gaps"] = int(np.count_nonzero(~ok))
    counts["merged_samples"] = int(np.count_nonzero(ok))
    return (ta[ok], gyro[ok], acc[ok], q[ok]), counts


def slerp(p: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """§5: shortest-arc slerp of unit quaternions (n, 4) with weights u (n,), normalised."""
    d = np.sum(p * v, axis=1)
    v = np.where((d < 0)[:, None], -v, v)
    d = np.abs(d)
    c0, c1 = 1.0 - u, u.copy()
    big = d <= SLERP_DOT
    th = np.arccos(d[big])
    c0[big] = np.sin((1.0 - u[big]) * th) / np.sin(th)
    c1[big] = np.sin(u[big] * th) / np.sin(th)
    q = c0[:, None] * p + c1[:, None] * v
    return q / np.sqrt(np.sum(q * q, axis=1))[:, None]


# ------------------------------------------------------------------------------------------ the samples file
def read_samples(path: Path) -> tuple[np.ndarray, ...]:
    """§3 (end): CSV t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz; an empty or non-numeric field is NaN."""
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines()[1:]:
        values = []
        for field in line.split(","):
            try:
                values.append(float(field))
            except ValueError:
                values.append(math.nan)
        rows.append(values)
    a = np.array(rows, np.float64)
    return a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7:11]


def long_samples(samples: tuple[np.ndarray, ...], spec: dict) -> tuple[np.ndarray, ...]:
    """§9 long segment: rows first_row..last_row (1-based) repeated, repetition r shifted by r * period_s."""
    sl = slice(spec["first_row"] - 1, spec["last_row"])
    parts = [[], [], [], []]
    for r in range(spec["repeats"]):
        shift = float(r) * spec["period_s"]
        parts[0].append(samples[0][sl] + shift)
        for i in (1, 2, 3):
            parts[i].append(samples[i][sl])
    return tuple(np.concatenate(p) for p in parts)


# ------------------------------------------------------------------------------------------ §4-§8 the reckoner
class Port:
    def __init__(self, model: Model, bug: str | None = None):
        assert bug is None or bug in BUGS
        self.model, self.bug = model, bug

    def validate(self, t, gyro, accel, q):
        """§4: accepted samples (in order) split into segments at gaps; counters."""
        values = np.column_stack([t, gyro, accel, q])
        finite = np.isfinite(values).all(axis=1)
        if self.bug == "nan_held":  # the bug: a non-finite value is replaced by the previous sample's
            for i in np.flatnonzero(~finite & np.isfinite(values[:, 0])):
                if i > 0:
                    values[i] = np.where(np.isfinite(values[i]), values[i], values[i - 1])
            finite = np.isfinite(values).all(axis=1)
        with np.errstate(invalid="ignore", over="ignore"):
            six = values[:, 1:7]
            in_range = finite & (np.sum(six * six, axis=1) <= MAX_NORM_SQ)
            dn = np.abs(np.sqrt(np.sum(values[:, 7:11] * values[:, 7:11], axis=1)) - 1.0)
            quat_ok = in_range & (dn <= QUAT_NORM_TOL)
        # t_last before sample i: the latest time among the earlier samples that passed the value checks (an
        # accepted sample's time is always the largest so far)
        times = np.where(quat_ok, values[:, 0], -np.inf)
        t_last = np.concatenate([[-np.inf], np.maximum.accumulate(times)[:-1]])
        accepted = quat_ok & (values[:, 0] > t_last)
        c = {"samples_in": int(t.shape[0]), "samples_accepted": int(np.count_nonzero(accepted)),
             "dropped_nonfinite": int(np.count_nonzero(~finite)),
             "dropped_out_of_range": int(np.count_nonzero(finite & ~in_range)),
             "dropped_bad_quat": int(np.count_nonzero(in_range & ~quat_ok)),
             "dropped_time_repeat": int(np.count_nonzero(quat_ok & (values[:, 0] == t_last))),
             "dropped_time_backwards": int(np.count_nonzero(quat_ok & (values[:, 0] < t_last))),
             "quat_renormalized": int(np.count_nonzero(accepted & (dn > RENORM_EPS)))}
        kept = values[accepted]
        cuts = np.flatnonzero(np.diff(kept[:, 0]) > MAX_GAP_S) + 1
        segments = np.split(kept, cuts) if kept.shape[0] else []
        c["gaps"], c["segments"] = int(cuts.shape[0]), len(segments)
        return segments, c

    def resample(self, seg: np.ndarray):
        """§5: one segment onto the grid: (absolute grid times, gyro, accel, q)."""
        rate = self.model.rate
        t0 = seg[0, 0]
        tr = seg[:, 0] - t0
        if self.bug == "time_float32":
            tr = tr.astype(np.float32).astype(np.float64)  # the bug: relative time kept in float32
        q = seg[:, 7:11] / np.linalg.norm(seg[:, 7:11], axis=1, keepdims=True)
        keep = np.ones(tr.shape[0], bool)
        keep[1:] = tr[1:] > tr[:-1]
        tr, values, q = tr[keep], seg[keep, 1:7], q[keep]
        if self.bug == "no_resampling":
            return t0 + tr, values[:, :3], values[:, 3:], q
        snap = SNAP_INTERVALS / rate
        last = tr[-1] + snap
        k_max = math.floor(last * rate)
        while (k_max + 1) / rate <= last:
            k_max += 1
        while k_max > 0 and k_max / rate > last:
            k_max -= 1
        g = np.arange(1, k_max + 1) / rate
        if self.bug == "time_float32":
            g = g.astype(np.float32).astype(np.float64)
        j = np.searchsorted(tr + snap, g, side="left")  # the first sample with g <= tr + snap
        u = np.minimum((g - tr[j - 1]) / (tr[j] - tr[j - 1]), 1.0)
        lin = values[j - 1] + u[:, None] * (values[j] - values[j - 1])
        qg = slerp(q[j - 1], q[j], u)
        times = np.concatenate([[t0], t0 + g])
        return (times, np.vstack([values[:1, :3], lin[:, :3]]), np.vstack([values[:1, 3:], lin[:, 3:]]),
                np.vstack([q[:1], qg]))

    def rotate(self, gyro, accel, q):
        """§6: R(q) gyro, R(q) accel in float64, then float32."""
        if self.bug == "quat_w_last":
            q = q[:, [3, 0, 1, 2]]  # the bug: the port's quaternion type is (x, y, z, w)
        w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        r = [[1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
             [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
             [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]]
        out = np.empty((q.shape[0], 6))
        for off, v in ((0, gyro), (3, accel)):
            for i in range(3):
                out[:, off + i] = r[i][0] * v[:, 0] + r[i][1] * v[:, 1] + r[i][2] * v[:, 2]
        if self.bug == "swap_gyro_accel":
            out = out[:, [3, 4, 5, 0, 1, 2]]
        return out.astype(np.float32)

    def run(self, t, gyro, accel, q, keep_rows=()):
        """§4-§8 on arrays of samples: rows (t, x, y, vx, vy), the windows of `keep_rows`, the counters."""
        if self.bug == "timestamps_ms":
            t = t * 1000.0  # the bug: milliseconds handed over as seconds
        segments, counters = self.validate(t, gyro, accel, q)
        W, S = self.model.window, self.model.step
        windows, stamps = [], []
        counters["resampled"] = 0
        for seg in segments:
            if seg.shape[0] < 2:  # a segment of one sample: its grid point 0 and no window
                counters["resampled"] += 1
                continue
            tg, g, a, qg = self.resample(seg)
            features = self.rotate(g, a, qg)
            counters["resampled"] += tg.shape[0]
            first = W if self.bug == "countdown_late" else W - 1  # §7: the W-th grid sample, then every S
            if self.bug == "window_before_newest":  # the bug: the model runs before the newest sample is written
                features = np.vstack([np.zeros((1, 6), np.float32), features[:-1]])  # (the ring starts zeroed)
            for e in range(first, tg.shape[0], S):
                windows.append(features[e - W + 1:e + 1].T)
                stamps.append(tg[e])
        x = np.array(windows, np.float32).reshape(-1, 6, W)
        v = self.model.run(x) if x.shape[0] else np.zeros((0, 2), np.float32)
        counters["inferences"] = int(v.shape[0])
        finite = np.isfinite(v).all(axis=1)
        counters["nonfinite_velocity"] = int(np.count_nonzero(~finite))
        counters["estimates"] = int(np.count_nonzero(finite))
        dt = S / self.model.rate  # §8
        rows, px, py = [], 0.0, 0.0
        if self.bug == "positions_float32":
            px, py = np.float32(0.0), np.float32(0.0)
        for i in np.flatnonzero(finite):
            vx, vy = v[i]
            if self.bug == "positions_float32":
                px, py = np.float32(px + vx * np.float32(dt)), np.float32(py + vy * np.float32(dt))
            else:
                px, py = px + float(vx) * dt, py + float(vy) * dt
            rows.append([float(stamps[i]), float(px), float(py), float(vx), float(vy)])
        kept = {str(r): x[r].tolist() for r in keep_rows if r < x.shape[0]}
        return rows, kept, counters


# ------------------------------------------------------------------------------------------ the whole kit
@functools.lru_cache(maxsize=None)
def _kit_files(kit_dir: Path) -> tuple:
    """The kit's files a port reads, read once per process (the tests run the port many times)."""
    kit = json.loads((kit_dir / "kit.json").read_text())
    golden = json.loads((kit_dir / "windows.json").read_text())
    x = np.array(golden["inputs"], np.float64).astype(np.float32)  # parse as double, cast to float32
    spec = json.loads((kit_dir / "long_segment.json").read_text())
    return kit, golden["stream_rows"], x, read_samples(kit_dir / "stream_samples.csv"), spec


@functools.lru_cache(maxsize=None)
def _model(path: Path) -> Model:
    return Model(path)


def port_outputs(kit_dir: Path, precision: str, bug: str | None = None, source: str = "samples",
                 long: bool = True, model_path: Path | None = None) -> dict:
    """Everything the port-output format holds for one precision: the golden windows' outputs, the stream's
    trajectory (from the samples or the events file) with vx, vy, the long segment's (`long`), the windows built
    for the kit's rows, and the counters. `model_path`: run another file than the kit's for `precision`."""
    kit, stream_rows, x, samples, spec = _kit_files(Path(kit_dir))
    model = _model(Path(model_path) if model_path else Path(kit_dir).parent / kit["artifacts"][precision]["file"])
    port = Port(model, bug)
    out = {"windows": {precision: model.run(x).tolist()}, "inputs": {}, "counters": {}, "trajectory": {}}
    if source == "events":
        merged, reader = read_events(Path(kit_dir) / "stream_events.txt")
        rows, kept, counters = port.run(*merged, keep_rows=stream_rows)
        out["counters"]["events"] = {**counters, **reader}
    else:
        rows, kept, counters = port.run(*samples, keep_rows=stream_rows)
        out["counters"]["samples"] = counters
    out["trajectory"][precision] = rows
    out["inputs"]["stream"] = kept
    if long:
        rows, kept, counters = port.run(*long_samples(samples, spec), keep_rows=spec["windows"]["rows"])
        out["long"] = {precision: rows}
        out["inputs"]["long"] = kept
        out["counters"]["long"] = {k: v for k, v in counters.items()
                                   if k not in ("inferences", "nonfinite_velocity", "estimates")}
        out["counters"]["long"]["windows"] = counters["inferences"]
    return out
