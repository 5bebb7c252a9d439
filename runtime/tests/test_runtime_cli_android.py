"""tinyio-reckon on Android sensor logs: waypoint metrics, the plot, malformed lines, exit codes."""
import json

import numpy as np
import pytest
from android_logs import write_log
from onnx_models import conv_model

from tinyio_runtime import metrics
from tinyio_runtime.cli import main
from tinyio_runtime.io import read_recording, read_trajectory_csv
from tinyio_runtime.reckoner import reckon_offline


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_android")
    garbage = ["1574655841000\tTYPE_GYROSCOPE\t0.1\tabc\t0.3\t3", "not a record"]
    return dict(model=conv_model(d / "model.onnx"),
                log=write_log(d / "walk.txt.gz", seconds=30.0, duplicates=5, out_of_order=5, garbage=garbage),
                no_gyro=write_log(d / "nogyro.txt", seconds=5.0, sensors=("acc", "rv")))


def run(argv, capsys):
    code = main([str(x) for x in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_reckon_android_log_reports_waypoint_metrics(files, capsys, tmp_path):
    out_csv, png = tmp_path / "traj.csv", tmp_path / "p.png"
    code, out, err = run([files["model"], "--input", files["log"], "--out", out_csv, "--plot", png], capsys)
    assert code == 0, err
    assert "android input" in out and "waypoint error" in out and "zero velocity" in out
    assert "path length ratio" in out and "ATE " not in out
    assert "malformed lines skipped: 2" in out and "orientation from TYPE_ROTATION_VECTOR" in out
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 1000

    rec = read_recording(files["log"])
    t_est, pos = read_trajectory_csv(out_csv)
    t_off, p_off = reckon_offline(files["model"], rec.t, rec.gyro, rec.accel, rec.game_rv)
    origin = metrics.interpolate_positions(rec.gt_t, rec.gt_xy, t_off[:1])[0]  # the waypoints' position then
    np.testing.assert_array_equal(t_est, t_off)
    assert np.abs(pos - (p_off + origin)).max() < 1e-9

    code, out, err = run([files["model"], "-i", files["log"], "-o", out_csv, "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["kind"] == "android" and res["gt_kind"] == "waypoints" and res["malformed_rows"] == 2
    assert res["input_meta"]["orientation"] == "TYPE_ROTATION_VECTOR"
    ref = metrics.waypoint_metrics(t_est, pos, rec.gt_t, rec.gt_xy)
    for k in ("waypoint_error", "zero_velocity_error", "error_ratio", "path_length_ratio", "waypoints"):
        assert res["metrics"][k] == pytest.approx(ref[k], rel=1e-9)
    assert res["metrics"]["waypoints"] >= 13  # a waypoint every 2 s over the 30 s the estimate spans, minus 1 s


def test_reckon_android_log_without_gyroscope_exit_2(files, capsys, tmp_path):
    code, out, err = run([files["model"], "-i", files["no_gyro"], "-o", tmp_path / "t.csv"], capsys)
    assert code == 2 and out == "" and "Traceback" not in err
    assert err.startswith("tinyio-reckon: error: ") and len(err.strip().splitlines()) == 1
    assert "no TYPE_GYROSCOPE" in err and "TYPE_ACCELEROMETER x" in err and "TYPE_ROTATION_VECTOR x" in err
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.parametrize("content", [b"", b"\x00\xff" * 100, b"hello\nworld\n"])
def test_reckon_unusable_log_exit_2(files, capsys, tmp_path, content):
    bad = tmp_path / "bad.txt"
    bad.write_bytes(content)
    code, out, err = run([files["model"], "-i", bad, "-o", tmp_path / "t.csv"], capsys)
    assert code == 2 and err.startswith("tinyio-reckon: error: ") and len(err.strip().splitlines()) == 1
