"""tinyio-reckon beside the step counter and standing still: --baseline, --waypoints, --orientation."""

import json

import numpy as np
import pytest
from onnx_models import conv_model
from synthetic_motion import gait

from tinyio_runtime import metrics, pdr
from tinyio_runtime.cli import main
from tinyio_runtime.io import read_recording, read_trajectory_csv, write_recording_csv

META = {"tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "200",
        "tinyio.channels": "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z",
        "tinyio.frame": "gravity_aligned_game_rv", "tinyio.version": "test"}
LEGS = [(60, 20.0), (50, 110.0)]  # 42 m, a left turn, 35 m: 110 steps in ~63 s
T0 = 1000.0  # the recording's clock


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    d = tmp_path_factory.mktemp("baselines")
    t, accel, q, xy = gait(LEGS)
    t = t + T0
    gyro = np.zeros_like(accel)
    # the ground truth in a frame of its own (motion capture): turned and shifted against the phone's
    c, s = np.cos(0.8), np.sin(0.8)
    gt = xy @ np.array([[c, -s], [s, c]]).T + [3.0, -7.0]
    return dict(dir=d, t=t, accel=accel, q=q, gt=gt, model=conv_model(d / "m.onnx", META),
                csv=write_recording_csv(d / "walk.csv", t, gyro, accel, q, gt_xy=gt))


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_dense_truth_in_another_frame_is_aligned_and_compared(walk, capsys, tmp_path):
    out_csv = tmp_path / "t.csv"
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", out_csv, "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    m, b = res["metrics"], res["baselines"]
    assert m["aligned"] is True and "unaligned" in m and b["aligned"] is True
    # the step counter counts every step of the walk and, aligned, follows the truth's L within half a step
    assert b["pdr"]["steps"] == 110 and b["pdr"]["distance_m"] == pytest.approx(77.0)
    assert b["whole"]["pdr"]["error"] < 0.5 and b["whole"]["pdr"]["error_ratio"] < 0.05
    assert b["whole"]["pdr"]["path_length_ratio"] == pytest.approx(1.0, abs=0.05)
    # the model's figures are those of its written trajectory on the same points, aligned the same way
    t_est, pos = read_trajectory_csv(out_csv)
    pts_t, pts_xy = metrics.truth_points(walk["t"], walk["gt"], "dense", t_est[0], t_est[-1])
    ref = metrics.aligned_error(t_est, pos, pts_t, pts_xy)
    for k in ("error", "zero_velocity_error", "error_ratio", "path_length_ratio", "points"):
        assert b["whole"]["model"][k] == pytest.approx(ref[k], rel=1e-9), k
        assert m[k] == pytest.approx(ref[k], rel=1e-9), k
    assert b["whole"]["standing_still"]["error"] == pytest.approx(ref["zero_velocity_error"])
    w = b["window"]
    assert w["window_s"] == 30.0 and w["pieces"] == int((pts_t[-1] - pts_t[0]) // 30)
    assert w["pdr"]["error_ratio"] < 0.1 and w["standing_still"]["error"] > 5.0


def test_text_report_shows_model_step_counter_and_standing_still(walk, capsys, tmp_path):
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", tmp_path / "t.csv"], capsys)
    assert code == 0, err
    assert "aligned error" in out and "unaligned ATE" in out
    lines = out.splitlines()
    assert any(ln.strip().startswith("model") for ln in lines)
    assert any(ln.strip().startswith("step counter") and "path" in ln for ln in lines)
    assert any(ln.strip().startswith("standing still") for ln in lines)
    assert "30 s pieces (2, each aligned)" in out and "110 steps" in out


def test_no_baseline(walk, capsys, tmp_path):
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", tmp_path / "t.csv", "--json", "--baseline",
                          "none"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["baselines"] is None and res["metrics"]["aligned"] is True


def test_waypoints_file_for_any_recording(walk, capsys, tmp_path):
    every = slice(0, None, 1000)  # a waypoint every 5 s
    wp = tmp_path / "wp.csv"
    np.savetxt(wp, np.column_stack([walk["t"][every], walk["gt"][every]]), delimiter=",", header="t,x,y",
               comments="", fmt="%.9f")
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", tmp_path / "t.csv", "--waypoints", wp, "--json"],
                         capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["gt_kind"] == "waypoints" and res["metrics"]["waypoints"] >= 12
    assert res["baselines"]["truth"] == "waypoints" and res["baselines"]["whole"]["pdr"]["error_ratio"] < 0.1
    assert "replacing the recording's own dense ground truth" in res["input_meta"]["ground_truth"]
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", tmp_path / "t.csv", "--waypoints", wp], capsys)
    assert "waypoint error" in out and "ground truth: waypoints from" in out


@pytest.mark.parametrize("text, expected", [
    (None, "no such waypoint file"),
    ("t,x\n1000,0\n1010,1\n", "must name t,x,y (has t,x; missing y)"),
    ("t,x,y\n1000,0,0\n1010,abc,1\n", "line 3: not a number"),
    ("t,x,y\n1000,0,0\n", "1 waypoint(s); need at least 2"),
    ("t,x,y\n1000,0,0\n1000,1,1\n", "appears twice"),
    ("t,x,y\n1000000,0,0\n1010000,1,1\n", "on the recording's clock"),  # milliseconds
    ("t,x,y\n1000,0,nan\n1010,1,1\n", "line 2: non-finite"),
])
def test_bad_waypoint_files_are_one_line_errors(walk, capsys, tmp_path, text, expected):
    wp = tmp_path / "wp.csv"
    if text is not None:
        wp.write_text(text)
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", tmp_path / "t.csv", "--waypoints", wp], capsys)
    assert code == 2 and expected in err and str(wp) in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_orientation_modes(walk, capsys, tmp_path):
    bare = write_recording_csv(tmp_path / "bare.csv", walk["t"], np.zeros_like(walk["accel"]), walk["accel"],
                               None, gt_xy=walk["gt"])
    code, out, err = run([walk["model"], "-i", bare, "-o", tmp_path / "t.csv", "--orientation", "phone"], capsys)
    assert code == 2 and "no orientation sensor" in err and err.count("\n") == 1
    code, out, err = run([walk["model"], "-i", bare, "-o", tmp_path / "t.csv", "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["orientation"] == "6-axis filter (gyro + accelerometer)"
    assert "no orientation sensor" in res["input_meta"]["orientation_note"]
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", tmp_path / "t.csv", "--orientation", "6axis"],
                         capsys)
    assert code == 0 and "orientation from 6-axis filter" in out and "was not used" in out


def test_plot_shows_the_step_counter(walk, capsys, tmp_path):
    pytest.importorskip("matplotlib", reason="matplotlib is not installed (pip install matplotlib; tinyio-export's "
                        "install brings it)")
    png = tmp_path / "p.png"
    code, out, err = run([walk["model"], "-i", walk["csv"], "-o", tmp_path / "t.csv", "--plot", png], capsys)
    assert code == 0, err
    assert png.stat().st_size > 10_000


def test_the_step_counter_of_the_replay_is_the_one_of_the_recording(walk):
    rec = read_recording(walk["csv"])
    res = pdr.recording_pdr(rec)
    assert res.steps == 110 and res.t[0] == pytest.approx(T0)
