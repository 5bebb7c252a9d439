"""Fault class: evaluate reads each sequence's rate, scores what it can, and names what it skipped and why."""
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from fault_helpers import cli, one_line_error  # noqa: F401 (cli: a fixture)

from tinyio_export.data.simulate import simulate_dataset
from tinyio_export.evaluate import evaluate_sequences, predictor_for
from tinyio_runtime import ronin

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "runtime" / "tests"))
from onnx_models import conv_model, save_model  # noqa: E402

pytest.importorskip("h5py")


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    """The same simulated walk (seed 7, 40 s) recorded at 200 Hz and at 100 Hz."""
    root = tmp_path_factory.mktemp("walks")
    for rate in (200, 100):
        simulate_dataset(root / f"hz{rate}", sequences=1, minutes=2 / 3, seed=7, rate_hz=rate)
    return root


def test_100hz_sequence_is_resampled_not_taken_as_200hz(walks, cli):
    code, out, err = cli("evaluate", "--data", walks / "hz100", "--json", "--step", 20)
    assert code == 0, err
    result = json.loads(out)
    (row,) = result["sequences"]
    assert row["resampled_from_hz"] == pytest.approx(100.0) and result["frames_per_minute"] == 12000
    assert "recorded at 100 Hz, resampled to the model's 200 Hz" in err
    reference = json.loads(cli("evaluate", "--data", walks / "hz200", "--json", "--step", 20)[1])["sequences"][0]
    # what the old reader did: the 100 Hz frames taken as 200 Hz (2-second windows into a 1-second model)
    predict, _, window, _ = predictor_for(None)
    as_200 = evaluate_sequences(predict, ronin.load_sequences(walks / "hz100", rate_hz=None), window, 20)
    misread = as_200["sequences"][0]["ate"]
    assert abs(row["ate"] - reference["ate"]) < abs(misread - reference["ate"])
    assert row["frames"] == pytest.approx(reference["frames"], abs=2)


def test_rte_window_follows_the_models_rate(walks, cli, tmp_path):
    meta = {"tinyio.window": "200", "tinyio.step": "10", "tinyio.sample_rate_hz": "100"}
    model = conv_model(tmp_path / "m100.onnx", meta)
    code, out, err = cli("evaluate", model, "--data", walks / "hz200", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["sample_rate_hz"] == 100 and result["frames_per_minute"] == 6000
    assert result["sequences"][0]["resampled_from_hz"] == pytest.approx(200.0)


def test_one_bad_sequence_does_not_abort_the_run(walks, tmp_path, cli):
    data = tmp_path / "mixed"
    shutil.copytree(walks / "hz200" / "seq_000", data / "good")
    shutil.copytree(walks / "hz200" / "seq_000", data / "imu_only")
    import h5py

    with h5py.File(data / "imu_only" / "data.hdf5", "r+") as f:
        del f["pose"]
    shutil.copytree(walks / "hz200" / "seq_000", data / "corrupt")
    (data / "corrupt" / "data.hdf5").write_bytes(b"\x00" * 1000)
    seq = ronin.load_sequence(walks / "hz200" / "seq_000")
    ronin.write_sequence(data / "short", ts=seq.ts[:205], gyro_uncalib=seq.gyro[:205], acce=seq.accel[:205],
                         game_rv=seq.game_rv[:205], tango_pos=seq.gt_pos[:205], tango_ori=seq.gt_ori[:205],
                         info={**seq.info, "imu_init_gyro_bias": [0, 0, 0], "imu_acce_scale": 1.0,
                               "imu_acce_bias": 0.0, "start_frame": 0})
    (data / "no_data").mkdir()
    shutil.copy(walks / "hz200" / "seq_000" / "info.json", data / "no_data")
    code, out, err = cli("evaluate", "--baseline", "zero-velocity", "--data", data)
    assert code == 1, err
    assert "good" in out and "mean" in out
    reasons = {line.split(":")[0].removeprefix("skipped "): line for line in out.splitlines()
               if line.startswith("skipped ")}
    assert set(reasons) == {"imu_only", "corrupt", "short", "no_data"}
    assert "no ground truth" in reasons["imu_only"] and "not an HDF5 file" in reasons["corrupt"]
    assert "too short" in reasons["short"] and "no data.hdf5" in reasons["no_data"]
    result = json.loads(cli("evaluate", "--baseline", "zero-velocity", "--data", data, "--json")[1])
    assert [r["sequence"] for r in result["sequences"]] == ["good"] and len(result["skipped"]) == 4


def test_nothing_usable_is_exit_2(tmp_path, walks, cli):
    shutil.copytree(walks / "hz200" / "seq_000", tmp_path / "d" / "corrupt")
    (tmp_path / "d" / "corrupt" / "data.hdf5").write_bytes(b"junk")
    code, _, err = cli("evaluate", "--data", tmp_path / "d")
    assert code == 2 and one_line_error(err) and "no sequence can be evaluated" in err


def test_models_evaluate_cannot_use_are_one_line(walks, tmp_path, cli):
    from onnx import helper

    junk = tmp_path / "junk.onnx"
    junk.write_bytes(np.random.default_rng(0).bytes(3000))
    nodes3 = [helper.make_node("ReduceMean", ["imu"], ["velocity"], axes=[2], keepdims=0)]
    three_out = save_model(nodes3, [], tmp_path / "three.onnx")  # declares [b, 2] velocities, returns [b, 6]
    cases = {junk: "cannot load ONNX model", Path(three_out): "the model fails on windows",
             tmp_path / "missing.onnx": "No such file"}
    for model, words in cases.items():
        code, _, err = cli("evaluate", model, "--data", walks / "hz200")
        assert code == 2 and one_line_error(err) and words in err, (model, err)


@pytest.mark.parametrize("flag, value", [("--step", 0), ("--step", -3), ("--threads", 0), ("--window", 1)])
def test_bad_numbers_are_one_line(walks, cli, flag, value):
    code, _, err = cli("evaluate", "--data", walks / "hz200", flag, value)
    assert code == 2 and one_line_error(err) and flag in err
