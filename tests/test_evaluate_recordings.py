"""`tinyio-export evaluate --data` on Android sensor logs: waypoint metrics per walk and their medians, the same
runtime input path for a checkpoint and its ONNX export, unreadable walks skipped (exit 1)."""
import gzip
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import randomize_batchnorm

from tinyio_export import TinyIO, TinyIOConfig, save_checkpoint
from tinyio_export.cli import main
from tinyio_export.export import export_artifacts
from tinyio_runtime import metrics
from tinyio_runtime.io import read_recording
from tinyio_runtime.reckoner import reckon_offline

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime" / "tests"))  # the log writer lives there
from android_logs import write_log  # noqa: E402

CONFIG = TinyIOConfig(stem_width=16, stage_widths=(16, 32, 64), stage_depths=(1, 1, 1), stage_strides=(2, 2, 2),
                      end_width=64, head_transition=16, head_fc=32)
SHARED = Path(os.environ.get("TINYIO_INDOOR_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"
                             / "indoor-location-2020"))


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("evrec")
    logs = root / "logs"
    (logs / "F1").mkdir(parents=True)
    (logs / "F2").mkdir()
    write_log(logs / "F1" / "a.txt.gz", seconds=16.0, seed=1)
    write_log(logs / "F2" / "b.txt", seconds=12.0, seed=2, garbage=["1\tTYPE_GYROSCOPE\tx\ty\tz\t3"])
    (logs / "F2" / "notes.txt").write_text("not a walk, not counted\n")
    ckpt = save_checkpoint(root / "m.pt", randomize_batchnorm(TinyIO(CONFIG)).eval())
    export_artifacts(ckpt, root / "out", formats=["onnx"], progress=False)
    return dict(root=root, logs=logs, ckpt=root / "m.pt", onnx=root / "out" / "tinyio.onnx")


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_checkpoint_and_onnx_give_the_waypoint_metrics_tinyio_reckon_gives(setup, capsys):
    results = {}
    for model in (setup["ckpt"], setup["onnx"]):
        code, out, err = run(["evaluate", model, "--data", setup["logs"], "--json"], capsys)
        assert code == 0, err
        results[model.suffix] = json.loads(out)
    pt, onnx = results[".pt"], results[".onnx"]
    assert [w["walk"] for w in onnx["walks"]] == ["a", "b"] and onnx["scored_waypoints"] == 2
    assert onnx["walks"][1]["malformed_rows"] == 1 and not onnx["skipped"]
    # the ONNX rows are what streaming the walk through the runtime's reckoner gives
    for row in onnx["walks"]:
        rec = read_recording(row["path"])
        t_est, pos = reckon_offline(setup["onnx"], rec.t, rec.gyro, rec.accel, rec.game_rv)
        pos = pos + metrics.interpolate_positions(rec.gt_t, rec.gt_xy, t_est[:1])[0]
        ref = metrics.waypoint_metrics(t_est, pos, rec.gt_t, rec.gt_xy)
        for k in ("waypoint_error", "zero_velocity_error", "error_ratio", "path_length_ratio", "waypoints"):
            assert row["metrics"][k] == pytest.approx(ref[k], rel=1e-6), k
    # the torch checkpoint goes through the same input path: the same numbers up to float32 inference
    for a, b in zip(pt["walks"], onnx["walks"]):
        assert a["estimates"] == b["estimates"] > 100
        assert a["metrics"]["waypoint_error"] == pytest.approx(b["metrics"]["waypoint_error"], rel=1e-4, abs=1e-6)
    med = onnx["waypoint_median"]
    assert med["waypoint_error"] == pytest.approx(np.median([w["metrics"]["waypoint_error"] for w in onnx["walks"]]))
    assert onnx["better_than_zero_velocity"] == sum(w["metrics"]["error_ratio"] < 1 for w in onnx["walks"])


def test_text_report_single_log_and_baseline(setup, capsys):
    code, out, err = run(["evaluate", setup["onnx"], "--data", setup["logs"] / "F1" / "a.txt.gz"], capsys)
    assert code == 0, err
    assert "1 recordings" in out and "median" in out and "better than zero velocity on" in out
    code, out, err = run(["evaluate", setup["onnx"], "--data", setup["logs"]], capsys)
    assert code == 0 and "malformed lines skipped: 1 in 1 walks (b 1)" in out
    code, out, err = run(["evaluate", "--baseline", "zero-velocity", "--data", setup["logs"], "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    for w in res["walks"]:  # standing still is the baseline itself: ratio 1, no path
        assert w["metrics"]["error_ratio"] == pytest.approx(1.0) and w["metrics"]["path_length_ratio"] == 0.0


def test_unreadable_walk_skipped_with_reason_rest_evaluated_exit_1(setup, capsys, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    write_log(logs / "good.txt.gz", seconds=10.0)
    (logs / "truncated.txt.gz").write_bytes(gzip.compress(b"x" * 5000)[:40])
    write_log(logs / "nogyro.txt", seconds=5.0, sensors=("acc", "rv"))
    code, out, err = run(["evaluate", setup["onnx"], "--data", logs, "--json"], capsys)
    assert code == 1
    res = json.loads(out)
    assert [w["walk"] for w in res["walks"]] == ["good"] and res["scored_waypoints"] == 1
    reasons = {Path(s["path"]).name: s["reason"] for s in res["skipped"]}
    assert set(reasons) == {"truncated.txt.gz", "nogyro.txt"} and "no TYPE_GYROSCOPE" in reasons["nogyro.txt"]
    assert "2 of 3 recordings skipped" in err and "Traceback" not in err
    code, out, err = run(["evaluate", setup["onnx"], "--data", logs], capsys)
    assert code == 1 and "SKIPPED" in out and "good" in out


def test_nothing_readable_exit_2(setup, capsys, tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("a note, not a walk\n")
    code, out, err = run(["evaluate", setup["onnx"], "--data", notes], capsys)
    assert code == 2 and "not an Android sensor log" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "a.txt.gz").write_bytes(b"")
    (tmp_path / "d" / "b.txt.gz").write_bytes(b"\x1f\x8b junk")
    code, out, err = run(["evaluate", setup["onnx"], "--data", tmp_path / "d"], capsys)
    assert code == 2 and "and 1 more recordings unreadable" in err and "Traceback" not in err


def test_unusable_model_exit_2(setup, capsys, tmp_path):
    code, out, err = run(["evaluate", tmp_path / "missing.onnx", "--data", setup["logs"]], capsys)
    assert code == 2 and err.startswith("tinyio-export: error:") and "Traceback" not in err
    code, out, err = run(["evaluate", setup["onnx"], "--baseline", "zero-velocity", "--data", setup["logs"]], capsys)
    assert code == 2 and "not both" in err


def test_real_floor_walk_evaluates():
    walks = sorted(SHARED.glob("site1/F4/*.txt.gz"))
    if not walks:
        pytest.skip(f"real walks not available ({SHARED}): set TINYIO_INDOOR_DATA to a folder holding "
                    f"site1/F4/<walk>.txt.gz, the Indoor Location Competition 2.0 sample data "
                    f"(github.com/location-competition/indoor-location-competition-20, "
                    f"data/site1/F4/path_data_files/*.txt, each gzipped)")
    from tinyio_export.evaluate import zero_velocity
    from tinyio_export.evaluate_recordings import evaluate_recordings

    res = evaluate_recordings(zero_velocity, walks[:2], 200, 10, 200.0)
    assert res["scored_waypoints"] == 2 and not res["skipped"]
    assert all(w["metrics"]["waypoints"] >= 2 for w in res["walks"])
