"""What killed runs leave behind is removed by the next run (never while a live run owns it), and never read.

Fault class "half-written or lost", staging (issue 15): SIGKILL mid-export left `.X.partial-*` (up to 75 MB) that no
later run removed; a killed `simulate` left `.seq_NNN.tmp-*`, which the sequence loader took for a sequence.
"""
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from _faults import one_line_error, run, small_export
from test_writes import _hold_lock, _leftovers

from tinyio_export.data.simulate import simulate_dataset
from tinyio_runtime.ronin import list_sequences, load_sequences


def test_a_killed_export_leaves_staging_that_the_next_export_removes(tmp_path, capsys):
    _, ckpt, _, _, _ = small_export()
    out = tmp_path / "artifacts"
    child = subprocess.Popen([sys.executable, "-m", "tinyio_export", "export", str(ckpt), "--out", str(out),
                              "--formats", "onnx,fp16", "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".artifacts.partial-*/*")) and time.monotonic() < deadline and child.poll() is None:
        time.sleep(0.05)
    child.send_signal(signal.SIGKILL)
    child.wait()
    stale = list(tmp_path.glob(".artifacts.partial-*"))
    assert stale and not out.exists(), "the export finished before it could be killed"
    code, _, err = run(capsys, "export", ckpt, "--out", out, "--formats", "onnx", "--quiet")
    assert code == 0, err
    assert _leftovers(tmp_path, "artifacts") == [] and (out / "manifest.json").is_file()


def test_staging_of_a_live_run_is_left_alone(tmp_path, capsys):
    _, ckpt, _, _, _ = small_export()
    out = tmp_path / "artifacts"
    live = tmp_path / ".artifacts.partial-live"
    live.mkdir()
    (live / "tinyio.onnx").write_bytes(b"being written")
    child = _hold_lock(out)
    try:
        code, _, err = run(capsys, "export", ckpt, "--out", out, "--formats", "onnx", "--quiet")
        one_line_error(code, err, "is being written by another run")
        assert (live / "tinyio.onnx").read_bytes() == b"being written"
    finally:
        child.kill()
        child.wait()


def test_old_folders_and_temp_files_of_a_killed_swap_are_removed(tmp_path, capsys):
    _, ckpt, _, _, _ = small_export()
    for name in (".artifacts.old-1234abcd", ".artifacts.partial-x1"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "tinyio.onnx").write_bytes(b"x" * 1000)
    (tmp_path / ".artifacts.lock").write_text("{}")  # a lock file no live process holds
    code, _, err = run(capsys, "export", ckpt, "--out", tmp_path / "artifacts", "--formats", "onnx", "--quiet")
    assert code == 0, err
    assert _leftovers(tmp_path, "artifacts") == []


def _killed_sequence_write(dataset: Path) -> Path:
    """What SIGKILL in the middle of write_sequence leaves: a hidden temp folder holding a (half) sequence."""
    tmp = dataset / ".seq_001.tmp-0123456789ab"
    shutil.copytree(dataset / "seq_000", tmp)
    with open(tmp / "data.hdf5", "r+b") as handle:
        handle.truncate(4096)
    return tmp


def test_the_sequence_loader_never_takes_a_temp_or_hidden_folder(tmp_path):
    dataset = tmp_path / "sim"
    simulate_dataset(dataset, sequences=1, minutes=0.2, seed=0)
    _killed_sequence_write(dataset)
    hidden = dataset / ".backup"
    shutil.copytree(dataset / "seq_000", hidden)
    assert [p.name for p in list_sequences(dataset)] == ["seq_000"]
    assert [s.name for s in load_sequences(dataset)] == ["seq_000"]


def test_the_next_simulate_removes_a_killed_ones_temp_folder(tmp_path, capsys):
    dataset = tmp_path / "sim"
    simulate_dataset(dataset, sequences=1, minutes=0.2, seed=0)
    tmp = _killed_sequence_write(dataset)
    code, _, err = run(capsys, "simulate", "--out", dataset, "--sequences", "2", "--minutes", "0.2", "--force")
    assert code == 0, err
    assert not tmp.exists() and sorted(p.name for p in dataset.iterdir()) == ["seq_000", "seq_001"]


def test_stale_removal_never_takes_a_lock_file(tmp_path):
    from tinyio_export.writes import remove_stale

    (tmp_path / ".out.lock").write_text("{}")
    (tmp_path / ".out.partial-1").mkdir()
    removed = remove_stale(tmp_path, [".out.*"])
    assert [p.name for p in removed] == [".out.partial-1"] and (tmp_path / ".out.lock").is_file()
