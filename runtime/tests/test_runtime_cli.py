"""tinyio-reckon CLI and recording I/O, on a CSV recording and a RoNIN-layout hdf5 sequence."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from onnx_models import conv_model

from tinyio_runtime import frames, metrics
from tinyio_runtime.cli import main
from tinyio_runtime.io import (
    RecordingError,
    read_recording,
    read_trajectory_csv,
    write_recording_csv,
    write_trajectory_csv,
)
from tinyio_runtime.reckoner import reckon_offline

RUNTIME_DIR = Path(__file__).resolve().parents[1]
META = {"tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "200",
        "tinyio.channels": "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z",
        "tinyio.frame": "gravity_aligned_game_rv", "tinyio.version": "test"}


def make_model(path, metadata=True):
    return conv_model(path, META if metadata else None)


def synthetic(seconds=40.0, rate=200.0, seed=0, t0=100.0):
    """A walk on a circle (gt) with an analytic phone orientation; game_rv has a yaw offset of 0.5 rad."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = t0 + np.arange(n) / rate + np.concatenate([[0.0], rng.uniform(-0.2, 0.2, n - 1) / rate])
    s = t - t0
    yaw = 0.1 * s
    phi = 0.2 * np.sin(1.3 * s)
    q_true = frames.quat_mul(frames.yaw_quat(yaw), frames.quat_from_axis_angle(np.array([1.0, 0, 0]), phi))
    gyro = np.stack([0.26 * np.cos(1.3 * s), 0.1 * np.sin(phi), 0.1 * np.cos(phi)], 1) + rng.normal(0, 0.01, (n, 3))
    aw = np.stack([0.5 * np.sin(2 * np.pi * 1.8 * s), 0.4 * np.cos(2 * np.pi * 1.8 * s),
                   1.2 * np.sin(2 * np.pi * 1.8 * s + 1) + 9.81], 1)
    accel = frames.quat_rotate(frames.quat_conj(q_true), aw) + rng.normal(0, 0.05, (n, 3))
    game_rv = frames.quat_mul(frames.yaw_quat(np.full(n, 0.5)), q_true)
    gt = np.stack([10 * np.cos(0.1 * s), 10 * np.sin(0.1 * s), np.zeros(n)], 1)
    return t, gyro, accel, game_rv, q_true, gt


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    model = make_model(d / "model.onnx")
    nometa = make_model(d / "nometa.onnx", metadata=False)
    t, g, a, q, q_true, gt = synthetic()
    csv_path = write_recording_csv(d / "rec.csv", t, g, a, q, gt_xy=gt[:, :2])
    from tinyio_runtime.ronin import write_sequence

    bias = np.array([0.01, -0.02, 0.005])
    seq = write_sequence(d / "seq_a", ts=t, gyro_uncalib=g + bias, acce=a, game_rv=q, tango_pos=gt,
                         tango_ori=q_true,
                         info={"imu_init_gyro_bias": bias.tolist(), "imu_acce_scale": 1.0, "imu_acce_bias": 0.0,
                               "start_calibration": [1.0, 0.0, 0.0, 0.0], "start_frame": 0})
    return dict(dir=d, model=model, nometa=nometa, csv=str(csv_path), seq=str(seq), t=t, g=g, a=a, q=q, gt=gt)


def run(argv, capsys):
    code = main([str(x) for x in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_csv_with_ground_truth(files, capsys, tmp_path):
    out_csv = tmp_path / "traj.csv"
    code, out, err = run([files["model"], "--input", files["csv"], "--out", out_csv], capsys)
    assert code == 0, err
    assert "ATE" in out and "RTE" in out and "PDE" in out and "input:" in out
    t_est, pos = read_trajectory_csv(out_csv)
    t_off, p_off = reckon_offline(files["model"], files["t"], files["g"], files["a"], files["q"])
    # the CLI streams with push_many and starts at the ground truth position one step before the first estimate
    origin = metrics.interpolate_positions(files["t"], files["gt"][:, :2], t_off[:1])[0]
    assert np.array_equal(t_est, t_off)
    assert np.abs(pos - (p_off + origin)).max() < 1e-9
    # metrics are those of the estimate interpolated to the gt times it covers
    code, out, _ = run([files["model"], "-i", files["csv"], "-o", out_csv, "--json"], capsys)
    res = json.loads(out)
    # a CSV's ground truth is in a frame of its own: the headline is aligned, RoNIN's unaligned figures beside it
    assert res["metrics"]["aligned"] is True and res["metrics"]["error"] >= 0
    unaligned = res["metrics"]["unaligned"]
    fpm = unaligned["frames_per_minute"]  # from the mean gt rate: ~12000 at 200 Hz
    assert abs(fpm - 12000) <= 5
    m = (files["t"] >= t_est[0]) & (files["t"] <= t_est[-1])
    ref = metrics.trajectory_metrics(metrics.interpolate_positions(t_est, pos, files["t"][m]), files["gt"][m, :2],
                                     frames_per_minute=fpm)
    assert code == 0 and res["kind"] == "csv" and res["estimates"] == len(t_est) - 1
    for k in ("ate", "rte", "pde"):
        assert unaligned[k] == pytest.approx(ref[k], rel=1e-9)
    assert res["stats"]["dropped"] == 0 and res["window"] == 200 and res["step"] == 10


def test_cli_ronin_hdf5_uses_init_rotor(files, capsys, tmp_path):
    from tinyio_runtime.ronin import load_sequence

    out_csv = tmp_path / "traj.csv"
    for inp in (files["seq"], os.path.join(files["seq"], "data.hdf5")):
        code, out, err = run([files["model"], "--input", inp, "--out", out_csv, "--json"], capsys)
        assert code == 0, err
        res = json.loads(out)
        assert res["kind"] == "ronin" and res["metrics"]["ate"] >= 0 and res["metrics"]["frames_per_minute"] == 12000
    seq = load_sequence(files["seq"])
    assert np.allclose(seq.init_rotor, frames.yaw_quat(-0.5), atol=1e-12)
    t_off, p_off = reckon_offline(files["model"], seq.ts, seq.gyro, seq.accel, seq.game_rv, rotor=seq.init_rotor)
    t_est, pos = read_trajectory_csv(out_csv)
    assert np.array_equal(t_est, t_off)
    assert np.abs((pos - pos[0]) - p_off).max() < 1e-9
    assert np.allclose(pos[0], metrics.interpolate_positions(seq.ts, seq.gt_pos[:, :2], t_est[:1])[0])


def test_cli_plot_and_progress(files, capsys, tmp_path):
    png = tmp_path / "traj.png"
    code, out, err = run([files["model"], "-i", files["csv"], "-o", tmp_path / "t.csv", "--plot", png,
                          "--progress"], capsys)
    assert code == 0, err
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"
    assert "100.0%" in err and err.endswith("\n")
    code, out, err = run([files["model"], "-i", files["csv"], "-o", tmp_path / "t.csv", "--no-progress"], capsys)
    assert code == 0 and err == ""


def test_cli_reports_bad_input(files, capsys, tmp_path):
    t, g, a, q = files["t"].copy(), files["g"].copy(), files["a"].copy(), files["q"].copy()
    g[100] = np.nan
    t[500] = t[499]
    q[700] *= 3.0
    t[3000:] += 2.0  # gap
    p = write_recording_csv(tmp_path / "bad.csv", t, g, a, q)
    lines = p.read_text().splitlines()
    lines.insert(50, "1,2,3")  # malformed row
    lines[60] = lines[60].replace(lines[60].split(",")[3], "", 1)  # empty field -> NaN
    p.write_text("\n".join(lines) + "\n")
    code, out, err = run([files["model"], "-i", p, "-o", tmp_path / "t.csv", "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    st = res["stats"]
    assert st["dropped_nonfinite"] == 2 and st["dropped_time_repeat"] == 1 and st["dropped_bad_quat"] == 1
    assert st["gaps"] == 1 and len(st["gap_events"]) == 1 and res["malformed_rows"] == 1
    assert res["metrics"] is None
    code, out, err = run([files["model"], "-i", p, "-o", tmp_path / "t.csv"], capsys)
    assert code == 0 and "gaps: 1" in out and "malformed CSV rows skipped: 1" in out and "no ground truth" in out


def _assert_usage_error(code, out, err):
    assert code == 2
    assert "Traceback" not in err and err.startswith("tinyio-reckon: error: ")
    assert len(err.strip().splitlines()) == 1


def test_cli_unusable_input_exit_2(files, capsys, tmp_path):
    model, o = files["model"], tmp_path / "t.csv"
    cases = []
    cases.append([model, "-i", tmp_path / "missing.csv", "-o", o])
    bad_header = tmp_path / "hdr.csv"
    bad_header.write_text("time,a,b\n1,2,3\n")
    cases.append([model, "-i", bad_header, "-o", o])
    empty = tmp_path / "empty.csv"
    empty.write_text("t,gx,gy,gz,ax,ay,az,qw,qx,qy,qz\n")
    cases.append([model, "-i", empty, "-o", o])
    short = write_recording_csv(tmp_path / "short.csv", files["t"][:150], files["g"][:150], files["a"][:150],
                                files["q"][:150])
    cases.append([model, "-i", short, "-o", o])
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"\xff\xfe\x00\x01" * 100)
    cases.append([model, "-i", binary, "-o", o])
    broken = tmp_path / "seq_broken"
    broken.mkdir()
    (broken / "data.hdf5").write_bytes(b"not hdf5")
    (broken / "info.json").write_text("{}")
    cases.append([model, "-i", broken, "-o", o])
    cases.append([tmp_path / "nomodel.onnx", "-i", files["csv"], "-o", o])
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"junk")
    cases.append([junk, "-i", files["csv"], "-o", o])
    cases.append([files["nometa"], "-i", files["csv"], "-o", o])
    cases.append([model, "-i", files["csv"], "-o", tmp_path / "no_dir" / "t.csv"])
    for argv in cases:
        code, out, err = run(argv, capsys)
        _assert_usage_error(code, out, err)
    code, out, err = run([files["nometa"], "-i", files["csv"], "-o", o, "--step", 10, "--rate", 200], capsys)
    assert code == 0, err


def test_io_roundtrip_and_errors(files, tmp_path):
    rec = read_recording(files["csv"])
    assert rec.kind == "csv" and rec.has_gt and len(rec) == len(files["t"]) and rec.rotor is None
    assert np.array_equal(rec.t, files["t"]) and np.array_equal(rec.game_rv, files["q"])
    rec2 = read_recording(files["seq"])
    assert rec2.kind == "ronin" and rec2.has_gt and rec2.rotor.shape == (4,)
    p = write_trajectory_csv(tmp_path / "x.csv", [1.0, 2.0], [[0.1, 0.2], [0.3, 1 / 3]])
    t, pos = read_trajectory_csv(p)
    assert p.read_text().splitlines()[0] == "t,x,y" and pos[1, 1] == 1 / 3
    with pytest.raises(RecordingError):
        read_recording(tmp_path / "nope.csv")
    # column order is free; extra columns ignored
    cols = "qw,qx,qy,qz,t,extra,gx,gy,gz,ax,ay,az"
    (tmp_path / "perm.csv").write_text(cols + "\n1,0,0,0,0.5,7,0.1,0.2,0.3,0,0,9.8\n")
    r = read_recording(tmp_path / "perm.csv")
    assert r.t[0] == 0.5 and np.array_equal(r.gyro[0], [0.1, 0.2, 0.3]) and not r.has_gt


def test_python_dash_m(files, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(RUNTIME_DIR) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "tinyio_runtime", files["model"], "--input", files["csv"],
                        "--out", str(tmp_path / "m.csv"), "--json"], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["estimates"] > 0
    r = subprocess.run([sys.executable, "-m", "tinyio_runtime", files["model"], "--input", "/nonexistent.csv",
                        "--out", str(tmp_path / "m.csv")], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
