"""Android sensor logs in the Indoor Location Competition 2.0 text format, written by the tests themselves.

A walk along a known path with a known orientation, each sensor on its own jittered clock; the lines of
every sensor are interleaved as a phone's logger writes them, with optional defects.
"""
import gzip
from pathlib import Path

import numpy as np

from tinyio_runtime import frames

G = 9.80665
T0_MS = 1574655839878


def walk(t):
    """Position (n,2), velocity (n,2) and orientation (n,4) device -> world of a device carried flat, its
    x axis along the walking direction (yaw = heading), tilted by a small constant roll."""
    speed, omega = 1.2, 0.15  # m/s, rad/s: a wide circle
    yaw = omega * t
    pos = np.stack([np.sin(yaw), 1.0 - np.cos(yaw)], axis=1) * speed / omega
    vel = np.stack([np.cos(yaw), np.sin(yaw)], axis=1) * speed
    tilt = frames.quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.3)
    q = frames.quat_mul(frames.yaw_quat(yaw), np.broadcast_to(tilt, (t.shape[0], 4)))
    return pos, vel, q


def sensor_values(t):
    """Device-frame accel (gravity included) and gyro, and the orientation, at times ``t`` (s)."""
    pos, vel, q = walk(t)
    speed, omega = 1.2, 0.15
    yaw = omega * t
    acc_w = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(t)], axis=1) * speed * omega
    acc_w[:, 2] += G
    qc = frames.quat_conj(q)
    accel = frames.quat_rotate(qc, acc_w)
    gyro = frames.quat_rotate(qc, np.broadcast_to([0.0, 0.0, omega], (t.shape[0], 3)))
    return accel, gyro, q


def write_log(path, seconds=20.0, rate=50.0, *, seed=0, sensors=("acc", "gyro", "rv"), game=False,
              duplicates=0, out_of_order=0, garbage=(), waypoint_every=2.0, rv_with_w=False):
    """Write a log; returns ``path``. ``sensors`` picks the streams; ``garbage`` lines are inserted verbatim
    after the header; ``duplicates``/``out_of_order``: that many lines repeated / swapped with a neighbour."""
    rng = np.random.default_rng(seed)
    lines = []
    n = int(seconds * rate)
    for kind, name in (("acc", "TYPE_ACCELEROMETER"), ("gyro", "TYPE_GYROSCOPE"), ("rv", "TYPE_ROTATION_VECTOR"),
                       ("game", "TYPE_GAME_ROTATION_VECTOR")):
        if kind not in sensors and not (kind == "game" and game):
            continue
        t_ms = np.round(np.arange(n) * 1000.0 / rate + rng.uniform(-4.0, 4.0, n) + 10.0).astype(np.int64)
        t_ms = np.unique(t_ms)
        accel, gyro, q = sensor_values(t_ms / 1000.0)
        if kind == "game":  # the game rotation vector's world: rotated by an arbitrary yaw
            q = frames.quat_mul(frames.yaw_quat(0.7), q)
        q = np.where(q[:, :1] < 0, -q, q)  # Android reports w >= 0
        for k, tm in enumerate(t_ms):
            if kind == "acc":
                vals = list(accel[k]) + [3]
            elif kind == "gyro":
                vals = list(gyro[k]) + [3]
            elif rv_with_w:
                vals = list(q[k, 1:]) + [q[k, 0], 3]
            else:
                vals = list(q[k, 1:]) + [3]
            lines.append((int(tm), name + "\t" + "\t".join(f"{v:.9g}" for v in vals)))
        lines.append((int(t_ms[5]), name + "_UNCALIBRATED\t1\t2\t3\t4\t5\t6\t3")
                     if kind in ("acc", "gyro") else (int(t_ms[5]), "TYPE_MAGNETIC_FIELD\t1\t2\t3\t3"))
    wt = np.arange(0.0, seconds, waypoint_every) + 0.1
    wpos, _, _ = walk(wt)
    for tw, (x, y) in zip(wt, wpos):
        lines.append((int(round(tw * 1000.0)), f"TYPE_WAYPOINT\t{x:.6f}\t{y:.6f}"))
    lines.sort(key=lambda r: r[0])
    for k in rng.choice(len(lines) - 1, size=out_of_order, replace=False):
        lines[k], lines[k + 1] = lines[k + 1], lines[k]
    for k in sorted(rng.choice(len(lines), size=duplicates, replace=False), reverse=True):
        lines.insert(k, lines[k])
    text = [f"#\tstartTime:{T0_MS}", "#\tBrand:TEST\tModel:FIXTURE\tAndroidName:8.1.0\tAPILevel:27"]
    text += list(garbage)
    text += [f"{T0_MS + tm}\t{rest}" for tm, rest in lines]
    text.append(f"#\tendTime:{T0_MS + int(seconds * 1000)}")
    data = ("\n".join(text) + "\n").encode("utf-8")
    path = Path(path)
    if path.suffix == ".gz":
        with gzip.open(path, "wb") as f:
            f.write(data)
    else:
        path.write_bytes(data)
    return path
