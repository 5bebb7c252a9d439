"""Fault class: tinyio-reckon's arguments and a model's metadata are bounded before anything is allocated."""
import resource

import numpy as np
import pytest
from onnx import TensorProto, helper
from reader_faults import META, model, walk  # noqa: F401 (model: a fixture)

from tinyio_runtime.cli import main
from tinyio_runtime.io import write_recording_csv
from tinyio_runtime.model import MAX_WINDOW, ModelMetadataError
from tinyio_runtime.reckoner import DeadReckoner, reckon_offline


def dynamic_window_model(path, metadata):
    """imu [b, 6, w] -> mean over time of the first two channels -> velocity [b, 2] (any window length)."""
    nodes = [helper.make_node("Slice", ["imu", "starts", "ends", "axes"], ["s"]),
             helper.make_node("ReduceMean", ["s"], ["velocity"], axes=[2], keepdims=0)]
    inits = [helper.make_tensor(n, TensorProto.INT64, [1], [v]) for n, v in (("starts", 0), ("ends", 2), ("axes", 1))]
    g = helper.make_graph(nodes, "dyn", [helper.make_tensor_value_info("imu", TensorProto.FLOAT, ["b", 6, "w"])],
                          [helper.make_tensor_value_info("velocity", TensorProto.FLOAT, ["b", 2])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    for k, v in metadata.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    import onnx

    onnx.save(m, str(path))
    return str(path)


@pytest.fixture
def csv_input(tmp_path):
    t, g, a, q, _, pos = walk(3.0)
    return str(write_recording_csv(tmp_path / "r.csv", t, g, a, q, gt_xy=pos[:, :2]))


def reckon(argv, capsys):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("extra, words", [
    (["--step", "400"], "step=400 must be in [1, window=200]"),
    (["--step", "0"], "--step must be >= 1"),
    (["--threads", "0"], "--threads must be >= 1"),
    (["--rate", "nan"], "--rate must be a finite number > 0"),
    (["--max-gap", "inf"], "--max-gap must be a finite number > 0"),
])
def test_bad_arguments_exit_2_in_one_line(model, csv_input, tmp_path, capsys, extra, words):
    code, err = reckon([model, "-i", csv_input, "-o", tmp_path / "t.csv", *extra], capsys)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t.csv").exists()


def test_step_longer_than_the_window_is_refused_by_the_library(model):
    with pytest.raises(ModelMetadataError, match="step=400"):
        DeadReckoner(model, step=400)
    t, g, a, q, _, _ = walk(3.0)
    with pytest.raises(ModelMetadataError, match="step=400"):
        reckon_offline(model, t, g, a, q, step=400)


@pytest.mark.parametrize("window", ["3000000", "3e6", "100000000", "1e8"])
def test_huge_metadata_window_is_refused_before_allocating(tmp_path, csv_input, capsys, window):
    path = dynamic_window_model(tmp_path / "huge.onnx", dict(META, **{"tinyio.window": window}))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    code, err = reckon([path, "-i", csv_input, "-o", tmp_path / "t.csv"], capsys)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert code == 2 and f"out of bounds [2, {MAX_WINDOW}]" in err and len(err.strip().splitlines()) == 1
    assert grown_mb < 200  # window=3e6 used to take 6.8 GB


def test_largest_allowed_window_runs(tmp_path):
    path = dynamic_window_model(tmp_path / "big.onnx", dict(META, **{"tinyio.window": str(MAX_WINDOW)}))
    rk = DeadReckoner(path, max_batch=1)
    assert rk.window == MAX_WINDOW and rk._ring.nbytes == MAX_WINDOW * 6 * 4


@pytest.mark.parametrize("key, value", [("tinyio.step", "2.5"), ("tinyio.step", "nan"),
                                        ("tinyio.sample_rate_hz", "inf"), ("tinyio.sample_rate_hz", "1e9")])
def test_bad_metadata_numbers_are_one_line(tmp_path, csv_input, capsys, key, value):
    path = dynamic_window_model(tmp_path / "bad.onnx", dict(META, **{key: value}))
    code, err = reckon([path, "-i", csv_input, "-o", tmp_path / "t.csv"], capsys)
    assert code == 2 and key.split(".")[1] in err and len(err.strip().splitlines()) == 1


def test_not_an_onnx_file_is_one_line(tmp_path, csv_input, capsys):
    fake = tmp_path / "fake.onnx"
    fake.write_bytes(np.random.default_rng(0).bytes(2000))
    code, err = reckon([fake, "-i", csv_input, "-o", tmp_path / "t.csv"], capsys)
    assert code == 2 and "cannot load ONNX model" in err and len(err.strip().splitlines()) == 1


def test_unwritable_out_is_one_line(model, csv_input, tmp_path, capsys):
    folder = tmp_path / "a_folder"  # a directory is no file to write (and holds no input)
    folder.mkdir()
    code, err = reckon([model, "-i", csv_input, "-o", folder], capsys)
    assert code == 2 and "cannot write" in err and len(err.strip().splitlines()) == 1
