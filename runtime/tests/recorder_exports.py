"""Sensor Logger and phyphox exports of a known walk, written by the tests themselves (zip or folder), in
either platform's conventions, with optional defects.

The walk is :func:`android_logs.sensor_values`'s: a phone carried tilted along a wide circle, so the
expected Android-convention arrays at any time are known exactly.
"""
import zipfile
from pathlib import Path

import numpy as np
from android_logs import sensor_values

from tinyio_runtime import frames

G = 9.80665
T0_NS = 1_700_000_000_000_000_000  # Sensor Logger's clock: Unix nanoseconds
PHYPHOX_SYSTEM_T0 = 1_700_000_100.25  # phyphox's START, Unix seconds


def _clock(seconds, rate, rng, jitter=0.2):
    n = int(seconds * rate)
    return np.arange(n) / rate + 0.05 + rng.uniform(-jitter, jitter, n) / rate


def expected(t_rel):
    """The walk's Android-convention (accel m/s^2 +g up, gyro rad/s, q device -> ENU) at ``t_rel`` s."""
    return sensor_values(np.asarray(t_rel, np.float64))


def _write(dest: Path, files: dict, as_zip: bool) -> Path:
    dest = Path(dest)
    if as_zip:
        with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as z:
            for name, text in files.items():
                z.writestr(name, text)
    else:
        for name, text in files.items():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            (dest / name).write_text(text)
    return dest


def _xyz_csv(t_ns, t_rel, v):
    rows = [f"{n},{s:.9f},{z:.9g},{y:.9g},{x:.9g}" for n, s, (x, y, z) in zip(t_ns, t_rel, v)]
    return "time,seconds_elapsed,z,y,x\n" + "\n".join(rows) + "\n"


def write_sensor_logger(dest, platform="android", *, seconds=20.0, rate=100.0, as_zip=True, standardised=False,
                        orientation=True, conjugate_orientation=False, accel_files=None, gyro=True,
                        garbage_lines=(), seed=0, metadata=True, subfolder=""):
    """A Sensor Logger export of the walk. Android: every sensor on its own jittered clock, with
    ``TotalAcceleration.csv``; iOS: one device-motion clock, acceleration without gravity plus gravity in
    iOS's sign (unless ``standardised``), the orientation in an x-north frame. ``accel_files`` picks which
    acceleration files exist (default: the platform's); ``conjugate_orientation`` writes world -> device
    quaternions; ``garbage_lines`` are appended to Gyroscope.csv."""
    rng = np.random.default_rng(seed)
    ios = platform == "ios"
    sign = -1.0 if ios and not standardised else 1.0
    if accel_files is None:
        accel_files = ("Accelerometer.csv", "Gravity.csv") if ios else (
            "TotalAcceleration.csv", "Accelerometer.csv", "Gravity.csv")
    shared = _clock(seconds, rate, rng)
    files = {}

    def clock():
        return shared if ios else _clock(seconds, rate, rng)

    for name in accel_files:
        t = clock()
        accel, _, q = expected(t)
        gravity = frames.quat_rotate(frames.quat_conj(q), np.broadcast_to([0.0, 0.0, G], accel.shape))
        values = {"TotalAcceleration.csv": accel, "Accelerometer.csv": accel - gravity, "Gravity.csv": gravity,
                  "AccelerometerUncalibrated.csv": accel / G if ios and not standardised else accel}[name]
        files[name] = _xyz_csv(T0_NS + np.round(t * 1e9).astype(np.int64), t, sign * values)
    if gyro:
        t = clock()
        files["Gyroscope.csv"] = _xyz_csv(T0_NS + np.round(t * 1e9).astype(np.int64), t, expected(t)[1])
        files["Gyroscope.csv"] += "".join(line + "\n" for line in garbage_lines)
    if orientation:
        t = clock()
        q = expected(t)[2]
        if ios:  # CoreMotion's x-north reference: another yaw origin than ENU's
            q = frames.quat_mul(frames.yaw_quat(np.full(t.shape, 1.1)), q)
        if conjugate_orientation:
            q = frames.quat_conj(q)
        t_ns = T0_NS + np.round(t * 1e9).astype(np.int64)
        rows = [f"{n},{s:.9f},{qz:.9g},{qy:.9g},{qx:.9g},{qw:.9g},0,0,0"
                for n, s, (qw, qx, qy, qz) in zip(t_ns, t, q)]
        files["Orientation.csv"] = "time,seconds_elapsed,qz,qy,qx,qw,roll,pitch,yaw\n" + "\n".join(rows) + "\n"
    if metadata:
        files["Metadata.csv"] = ("version,device name,recording epoch time,recording time,recording timezone,"
                                 "platform,appVersion,device id,sensors,sampleRateMs,standardisation\n"
                                 f"3,TestPhone,{T0_NS // 1_000_000},2023-11-14_22-13-20,UTC,{platform},1.30,x,"
                                 f"Accelerometer|Gyroscope,10,{'true' if standardised else 'false'}\n")
    if subfolder:
        files = {f"{subfolder}/{k}": v for k, v in files.items()}
    return _write(dest, files, as_zip)


def _phyphox_csv(t, v, names, delimiter, decimal):
    header = delimiter.join(f'"{n}"' for n in names)
    lines = []
    for row in np.column_stack([t, v]):
        cells = [f"{x:.9E}" for x in row]
        lines.append(delimiter.join(c.replace(".", decimal) for c in cells))
    return header + "\n" + "\n".join(lines) + "\n"


def write_phyphox(dest, *, sets=("Accelerometer", "Gyroscope"), seconds=20.0, rate=100.0, as_zip=True,
                  delimiter=",", decimal=".", pause=None, seed=0, time_csv=True, raw_data=False, base_os="Android"):
    """A phyphox export of the walk (Android's convention on both platforms, as phyphox writes it).
    ``sets``: of "Accelerometer", "Gyroscope", "Linear Acceleration", "Gravity". ``pause=(at, length)`` pauses
    the experiment: experiment time runs on, meta/time.csv says when it resumed. ``raw_data`` writes one
    ``Raw Data.csv`` of the accelerometer, as the built-in "Acceleration with g" experiment does."""
    rng = np.random.default_rng(seed)
    files = {}
    columns = {"Accelerometer": ("Acceleration", "m/s^2"), "Gyroscope": ("Gyroscope", "rad/s"),
               "Linear Acceleration": ("Linear Acceleration", "m/s^2"), "Gravity": ("Acceleration", "m/s^2")}
    for name in (("Accelerometer",) if raw_data else sets):
        t_exp = np.sort(_clock(seconds, rate, rng))
        t_walk = t_exp + (pause[1] * (t_exp > pause[0]) if pause else 0.0)  # the walk went on while paused
        accel, gyro, q = expected(t_walk)
        gravity = frames.quat_rotate(frames.quat_conj(q), np.broadcast_to([0.0, 0.0, G], accel.shape))
        values = {"Accelerometer": accel, "Gyroscope": gyro, "Linear Acceleration": accel - gravity,
                  "Gravity": gravity}[name]
        what, unit = columns[name]
        names = ["Time (s)"] + [f"{what} {a} ({unit})" for a in "xyz"]
        if raw_data:
            names.append("Absolute acceleration (m/s^2)")
            values = np.column_stack([values, np.linalg.norm(values, axis=1)])
        files[("Raw Data" if raw_data else name) + ".csv"] = _phyphox_csv(t_exp, values, names, delimiter, decimal)
    files["meta/device.csv"] = f'"property","value"\n"deviceModel","Test"\n"deviceBaseOS","{base_os}"\n'
    if time_csv:
        events = [("START", 0.0, PHYPHOX_SYSTEM_T0)]
        if pause:
            events += [("PAUSE", pause[0], PHYPHOX_SYSTEM_T0 + pause[0]),
                       ("START", pause[0], PHYPHOX_SYSTEM_T0 + pause[0] + pause[1])]
        rows = [delimiter.join([f'"{e}"', f"{x:.15E}".replace(".", decimal), f"{s:.15E}".replace(".", decimal),
                                '"text"']) for e, x, s in events]
        header = delimiter.join(['"event"', '"experiment time"', '"system time"', '"system time text"'])
        files["meta/time.csv"] = header + "\n" + "\n".join(rows) + "\n"
    return _write(dest, files, as_zip)
