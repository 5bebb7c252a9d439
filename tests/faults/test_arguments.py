"""Fault class: every command's numbers and output paths are checked before any work, one line, exit 2."""
import tempfile
from pathlib import Path

import pytest
from fault_helpers import cli, one_line_error  # noqa: F401 (cli: a fixture)

from tinyio_export import save_checkpoint
from tinyio_export.data.simulate import check_simulation_size, simulate_dataset

pytest.importorskip("h5py")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("args")
    simulate_dataset(root / "seqs", sequences=2, minutes=0.2, seed=3)
    return root / "seqs"


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nobody can write in: chmod 555, or (as root, who ignores modes) /sys."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    for candidate in (folder, Path("/sys")):
        try:
            with tempfile.TemporaryFile(dir=candidate):
                pass
        except OSError:
            yield candidate
            break
    else:
        pytest.skip("no read-only folder on this machine (as root, chmod does not stop writes and /sys is writable: "
                    "run as a normal user)")
    folder.chmod(0o755)


@pytest.mark.parametrize("extra, words", [
    (["--minutes", "0"], "--minutes"), (["--minutes", "-1"], "--minutes"), (["--minutes", "nan"], "--minutes"),
    (["--minutes", "inf"], "--minutes"), (["--minutes", "1e9"], "minutes must be in (0, 60]"),
    (["--minutes", "600"], "minutes must be in (0, 60]"), (["--seed", "-1"], "--seed"),
    (["--sequences", "-1"], "--sequences"), (["--sequences", "0"], "--sequences"),
    (["--sequences", "100000"], "sequences must be an integer in [1, 10000]"),
])
def test_simulate_limits(tmp_path, cli, extra, words):
    code, out, err = cli("simulate", "--out", tmp_path / "sim", *extra)
    assert code == 2 and one_line_error(err) and words in err, err
    assert not (tmp_path / "sim").exists() and "wrote" not in out


def test_simulate_library_limits():
    for bad in (0, -1, float("nan"), float("inf"), 1e9, 600):
        with pytest.raises(ValueError, match="minutes"):
            check_simulation_size(bad)
    with pytest.raises(ValueError, match="seed"):
        simulate_dataset("unused", sequences=1, minutes=0.1, seed=-1)


@pytest.mark.parametrize("extra, words", [
    (["--epochs", "0"], "--epochs"), (["--lr", "0"], "--lr"), (["--lr", "nan"], "--lr"),
    (["--batch-size", "0"], "--batch-size"), (["--batch-size", "-5"], "--batch-size"),
    (["--threads", "0"], "--threads"), (["--step", "0"], "--step"), (["--patience", "-1"], "--patience"),
    (["--max-batches", "0"], "--max-batches"), (["--seed", "-2"], "--seed"),
])
def test_train_numbers(tmp_path, data, cli, extra, words):
    code, _, err = cli("train", "--data", data, "--out", tmp_path / "m.pt", *extra)
    assert code == 2 and one_line_error(err) and words in err, err
    assert not (tmp_path / "m.pt").exists()


def test_train_and_fuse_out_a_directory(tmp_path, data, cli):
    code, _, err = cli("train", "--data", data, "--out", tmp_path)
    assert code == 2 and one_line_error(err) and "is a directory" in err
    code, _, err = cli("fuse", "--out", tmp_path)
    assert code == 2 and one_line_error(err) and "is a directory" in err


def test_read_only_out(read_only_dir, data, cli, tmp_path):
    for argv in (("fuse", "--out", read_only_dir / "d.pt"),
                 ("train", "--data", data, "--out", read_only_dir / "m.pt", "--epochs", 1),
                 ("simulate", "--out", read_only_dir / "sim", "--minutes", 0.1)):
        code, _, err = cli(*argv)
        assert code == 2 and one_line_error(err) and "cannot write" in err, (argv, err)


def test_verify_junit_directory_is_refused_before_the_checks(tmp_path, cli):
    from tinyio_export import TinyIO

    save_checkpoint(tmp_path / "m.pt", TinyIO())
    (tmp_path / "art").mkdir()
    (tmp_path / "reports").mkdir()  # a directory that holds none of verify's inputs
    code, _, err = cli("verify", tmp_path / "m.pt", tmp_path / "art", "--junit", tmp_path / "reports")
    assert code == 2 and one_line_error(err) and "--junit" in err and "is a directory" in err


def test_an_os_error_is_one_line(tmp_path, cli):
    (tmp_path / "file").write_text("x")
    code, _, err = cli("simulate", "--out", tmp_path / "file" / "sub", "--minutes", 0.1)
    assert code == 2 and one_line_error(err)


@pytest.mark.parametrize("command", ["profile", "fuse", "evaluate", "deploy", "export", "verify"])
def test_commands_that_load_checkpoints_take_window(command, cli):
    code, out, _ = cli(command, "--help")
    assert code == 0 and "--window" in out


@pytest.mark.parametrize("argv, flag", [
    (["verify", "ckpt.pt", "art", "--threads", "0"], "--threads"),
    (["verify", "ckpt.pt", "art", "--windows", "0"], "--windows"),
    (["verify", "ckpt.pt", "art", "--seconds", "nan"], "--seconds"),
    (["export", "--out", "o", "--latency-runs", "0"], "--latency-runs"),
    (["export", "--out", "o", "--window", "1"], "--window"),
    (["deploy", "--replay-seconds", "inf"], "--replay-seconds"),
])
def test_verify_export_deploy_numbers(cli, argv, flag):
    code, _, err = cli(*argv)
    assert code == 2 and one_line_error(err) and flag in err, err
