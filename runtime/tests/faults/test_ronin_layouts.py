"""Fault class: RoNIN layouts read as RoNIN writes them (IMU-only sequences, NaN frames, info.json values)."""
import json

import numpy as np
import pytest
from reader_faults import model, walk, write_walk  # noqa: F401 (model: a fixture)

from tinyio_runtime import ronin
from tinyio_runtime.cli import main
from tinyio_runtime.io import read_recording, write_recording_csv

h5py = pytest.importorskip("h5py")


def reckon(model, source, tmp_path, capsys, *extra):
    code = main([model, "-i", str(source), "-o", str(tmp_path / "t.csv"), *extra])
    out, err = capsys.readouterr()
    return code, out, err


def test_imu_only_sequence_is_reckoned_without_ground_truth(tmp_path, model, capsys):
    write_walk(tmp_path / "imu_only", seconds=10.0, pose=False)
    code, out, err = reckon(model, tmp_path / "imu_only", tmp_path, capsys)
    assert code == 0, err
    assert "no ground truth: no metrics" in out
    # the training / evaluation reader, which needs ground truth, says why it refuses
    with pytest.raises(ronin.SequenceFormatError, match="IMU-only"):
        ronin.load_sequence(tmp_path / "imu_only")
    seq = ronin.load_sequence(tmp_path / "imu_only", require_gt=False)
    assert not seq.has_gt and np.array_equal(seq.init_rotor, [1.0, 0.0, 0.0, 0.0])


def test_one_nan_follows_one_rule_in_hdf5_and_csv(tmp_path, model, capsys):
    t, g, a, q, ori, pos = walk(10.0)
    a = a.copy()
    a[777, 1] = np.nan
    with h5py.File(write_walk(tmp_path / "seq", seconds=10.0) / "data.hdf5", "r+") as f:
        f["synced/acce"][...] = a
    write_recording_csv(tmp_path / "r.csv", t, g, a, q, gt_xy=pos[:, :2])
    results = {}
    for source in (tmp_path / "seq", tmp_path / "r.csv"):
        code, out, err = reckon(model, source, tmp_path, capsys, "--json")
        assert code == 0, err
        results[source.suffix] = json.loads(out)
    hdf5, csv = results[""], results[".csv"]
    # the same sample is dropped and counted in both: by the reader (hdf5) or the reckoner (CSV)
    assert hdf5["dropped_nonfinite_by_reader"] == 1 and hdf5["stats"]["dropped_nonfinite"] == 0
    assert csv["stats"]["dropped_nonfinite"] == 1
    assert hdf5["stats"]["samples_accepted"] == csv["stats"]["samples_accepted"] == len(t) - 1
    assert hdf5["estimates"] == csv["estimates"]


def test_too_few_finite_frames_are_refused(tmp_path, model, capsys):
    folder = write_walk(tmp_path / "seq", seconds=2.0)
    with h5py.File(folder / "data.hdf5", "r+") as f:
        f["synced/gyro_uncalib"][1:] = np.nan
    code, _, err = reckon(model, folder, tmp_path, capsys)
    assert code == 2 and "only 1 of 400 frames" in err and len(err.strip().splitlines()) == 1


def test_nan_before_start_frame_keeps_the_cut_on_the_same_frame(tmp_path):
    folder = write_walk(tmp_path / "seq", seconds=2.0, info={"start_frame": 50})
    t = walk(2.0)[0]
    with h5py.File(folder / "data.hdf5", "r+") as f:
        f["synced/acce"][10, 0] = np.nan
    seq = ronin.load_sequence(folder)
    assert seq.ts[0] == t[50] and seq.dropped_nonfinite == 1


@pytest.mark.parametrize("value", ["NaN", "Infinity", "1.5", "\"3\"", "true"])
def test_bad_start_frame_is_one_line(tmp_path, model, capsys, value):
    folder = write_walk(tmp_path / "seq", seconds=2.0)
    text = (folder / "info.json").read_text().replace('"start_frame": 0', f'"start_frame": {value}')
    (folder / "info.json").write_text(text)
    code, _, err = reckon(model, folder, tmp_path, capsys)
    assert code == 2 and "start_frame must be an integer" in err and len(err.strip().splitlines()) == 1


def test_missing_hdf5_says_no_such_file(tmp_path, model, capsys):
    code, _, err = reckon(model, tmp_path / "foo.hdf5", tmp_path, capsys)
    assert code == 2 and "no such file" in err and "not a sequence folder" not in err
    folder = write_walk(tmp_path / "seq", seconds=2.0)
    (folder / "data.hdf5").unlink()
    code, _, err = reckon(model, folder, tmp_path, capsys)
    assert code == 2 and "data.hdf5: no such file" in err


def test_corrupt_hdf5_is_one_line(tmp_path, model, capsys):
    folder = write_walk(tmp_path / "seq", seconds=2.0)
    (folder / "data.hdf5").write_bytes(np.random.default_rng(0).bytes(4096))
    code, _, err = reckon(model, folder, tmp_path, capsys)
    assert code == 2 and "not an HDF5 file" in err and len(err.strip().splitlines()) == 1


def test_bom_info_json_is_read(tmp_path):
    folder = write_walk(tmp_path / "seq", seconds=2.0)
    (folder / "info.json").write_bytes(b"\xef\xbb\xbf" + (folder / "info.json").read_bytes())
    assert read_recording(folder).kind == "ronin"
