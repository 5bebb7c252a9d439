"""Fault class: train, verify and export's calibration read the rate from the timestamps too (200 Hz windows)."""
import numpy as np
import pytest
from fault_helpers import cli, one_line_error  # noqa: F401 (cli: a fixture)

from tinyio_export.data.simulate import simulate_dataset

h5py = pytest.importorskip("h5py")


@pytest.fixture(scope="module")
def at_100hz(tmp_path_factory):
    root = tmp_path_factory.mktemp("rate") / "seqs"
    simulate_dataset(root, sequences=2, minutes=0.25, seed=5, rate_hz=100)
    return root


def test_train_resamples_and_says_so(at_100hz, tmp_path, cli):
    code, _, err = cli("train", "--data", at_100hz, "--out", tmp_path / "m.pt", "--epochs", 1, "--max-batches", 1,
                       "--batch-size", 8)
    assert code == 0, err
    assert err.count("recorded at 100 Hz, resampled to 200 Hz") == 2


def test_train_leaves_out_imu_only_sequences(at_100hz, tmp_path, capsys):
    import shutil

    from tinyio_export.data.training_set import find_sources

    shutil.copytree(at_100hz, tmp_path / "d")
    with h5py.File(tmp_path / "d" / "seq_001" / "data.hdf5", "r+") as f:
        del f["pose"]
    (seq,) = find_sources([tmp_path / "d"]).sequences
    assert seq.name == "seq_000" and np.allclose(np.diff(seq.ts), 1 / 200)
    assert "seq_001: left out of training: an IMU-only sequence" in capsys.readouterr().err


def test_verify_and_export_read_sequences_at_200hz(at_100hz):
    from tinyio_export.export.inputs import load_sequences_for as export_sequences
    from tinyio_export.verify.job import load_check_sequences as verify_sequences

    for seqs in (verify_sequences(str(at_100hz))[0], export_sequences(at_100hz, "calibration")):
        assert len(seqs) == 2
        for seq in seqs:
            assert seq.resampled_from_hz == pytest.approx(100.0) and np.allclose(np.diff(seq.ts), 1 / 200)


def test_millisecond_training_data_is_named(tmp_path, at_100hz, cli):
    import shutil

    shutil.copytree(at_100hz, tmp_path / "d")
    for seq in ("seq_000", "seq_001"):
        with h5py.File(tmp_path / "d" / seq / "data.hdf5", "r+") as f:
            f["synced/time"][...] = f["synced/time"][...] * 1000
    code, _, err = cli("train", "--data", tmp_path / "d", "--out", tmp_path / "m.pt")
    assert code == 2 and one_line_error(err) and "look like milliseconds" in err
