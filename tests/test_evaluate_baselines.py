"""`tinyio-export evaluate --baseline pdr`: the model beside the step counter and standing still on CSVs (dense
ground truth in its own frame) and Android logs (waypoints), with the medians per folder or per name pattern."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tinyio_export.cli import main
from tinyio_export.evaluate_recordings import find_recordings, group_of
from tinyio_runtime.io import write_recording_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime" / "tests"))  # fixtures' writers live there
from android_logs import write_log  # noqa: E402
from onnx_models import conv_model  # noqa: E402
from synthetic_motion import gait  # noqa: E402

META = {"tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "200",
        "tinyio.channels": "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z",
        "tinyio.frame": "gravity_aligned_game_rv", "tinyio.version": "test"}


def _walk_csv(path, legs, seed, turn_rad):
    t, accel, q, xy = gait(legs, seed=seed)
    c, s = np.cos(turn_rad), np.sin(turn_rad)
    return write_recording_csv(path, t + 50.0, np.zeros_like(accel), accel, q,
                               gt_xy=xy @ np.array([[c, -s], [s, c]]).T)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("evbase")
    (root / "lab").mkdir()
    (root / "floor").mkdir()
    _walk_csv(root / "lab" / "anna_Texting.csv", [(70, 0.0)], 1, 0.3)
    _walk_csv(root / "lab" / "ben_Texting.csv", [(40, 0.0), (40, 90.0)], 2, -1.0)
    _walk_csv(root / "lab" / "ben_Pocket.csv", [(75, 45.0)], 3, 2.0)
    (root / "lab" / "notes.csv").write_text("what,when\nlab,today\n")  # not a recording: not listed
    write_log(root / "floor" / "w1.txt.gz", seconds=40.0, seed=4)
    return dict(root=root, model=conv_model(root / "m.onnx", META))


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_find_recordings_and_groups(data):
    found = find_recordings(data["root"])
    assert [p.name for p in found] == ["w1.txt.gz", "anna_Texting.csv", "ben_Pocket.csv", "ben_Texting.csv"]
    assert group_of(found[1], data["root"]) == "lab"
    assert group_of(found[1], data["root"], r"_([A-Za-z]+)\.csv") == "Texting"
    assert group_of(found[0], data["root"], r"_([A-Za-z]+)\.csv") == "floor"  # no match: its folder


def test_baseline_pdr_medians_per_folder(data, capsys):
    code, out, err = run(["evaluate", data["model"], "--data", data["root"], "--baseline", "pdr", "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    walks = {w["walk"]: w for w in res["walks"]}
    assert set(walks) == {"w1", "anna_Texting", "ben_Texting", "ben_Pocket"}
    csv_rows = [walks[n] for n in ("anna_Texting", "ben_Texting", "ben_Pocket")]
    for w in csv_rows:  # dense truth in its own frame: aligned, the step counter follows it
        assert w["metrics"]["aligned"] is True and w["baselines"]["aligned"] is True
        assert w["baselines"]["whole"]["pdr"]["error_ratio"] < 0.1
    assert walks["ben_Texting"]["baselines"]["pdr"]["steps"] == 80
    assert walks["w1"]["gt_kind"] == "waypoints" and walks["w1"]["baselines"]["truth"] == "waypoints"
    med = res["baseline_medians"]
    assert set(med) == {"lab", "floor", "all"} and med["lab"]["walks"] == 3 and med["all"]["walks"] == 4
    ratios = [w["baselines"]["whole"]["pdr"]["error_ratio"] for w in csv_rows]
    assert med["lab"]["whole"]["pdr"]["error_ratio"] == pytest.approx(np.median(ratios))
    wins = sum(w["baselines"]["whole"]["model"]["error"] < w["baselines"]["whole"]["pdr"]["error"] for w in csv_rows)
    assert med["lab"]["whole"]["model_wins"] == wins
    assert med["lab"]["window"]["walks"] == 3  # every CSV walk is longer than a 30 s piece
    assert "0.7 m a step" in res["baseline"]["pdr"]


def test_baseline_pdr_text_and_group_by(data, capsys):
    code, out, err = run(["evaluate", data["model"], "--data", data["root"] / "lab", "--baseline", "pdr",
                          "--group-by", r"_([A-Za-z]+)\.csv"], capsys)
    assert code == 0, err
    assert "model vs step counter vs standing still" in out and "medians per group" in out
    groups = [ln.split()[0] for ln in out.splitlines() if ln.split() and ln.split()[0] in ("Texting", "Pocket", "all")]
    assert groups == ["Pocket", "Texting", "all"]
    assert "step counter: steps at peaks of low-passed |a|" in out
    code, out, err = run(["evaluate", data["model"], "--data", data["root"], "--baseline", "pdr", "--group-by", "(["],
                         capsys)
    assert code == 2 and "not a regular expression" in err


def test_without_baseline_a_csv_folder_is_scored_aligned(data, capsys):
    code, out, err = run(["evaluate", data["model"], "--data", data["root"] / "lab", "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["scored_dense_aligned"] == 3 and "baseline_medians" not in res
    assert all(w["baselines"] is None for w in res["walks"])
