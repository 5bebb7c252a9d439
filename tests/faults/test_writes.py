"""Every output is written by one run at a time, checked before the work, and never half-written.

Fault class "half-written or lost" (issue 15): a full disk aborted the export with a C++ dump and left a
half-written staging folder; two exports into one `--out` both exited 0, the second silently replacing the first;
a symlink or mount point as `--out` gave a traceback after the whole export, and `--force` replaced a symlink by
a folder and left a `.old-*` link. A full disk is simulated by making the writer raise the errno the kernel
would (no root, no small file system needed).
"""
import errno
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from _faults import copy_export, one_line_error, run, small_export

from tinyio_export import writes


def _leftovers(parent: Path, name: str) -> list[str]:
    """Everything an export of `name` could leave in `parent` besides the finished folder."""
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{name}"))


@pytest.fixture(scope="module")
def ckpt():
    return small_export()[1]


def _hold_lock(target: Path) -> subprocess.Popen:
    """A child process that holds the output lock of `target` until killed."""
    code = textwrap.dedent(f"""
        import sys, time
        from tinyio_export.writes import output_lock
        with output_lock({str(target)!r}):
            print("locked", flush=True)
            time.sleep(120)
    """)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "locked"
    return child


def test_a_second_export_into_a_locked_out_fails_naming_the_holder(tmp_path, capsys, ckpt):
    out = tmp_path / "artifacts"
    child = _hold_lock(out)
    try:
        code, _, err = run(capsys, "export", ckpt, "--out", out, "--formats", "onnx", "--quiet", "--force")
        one_line_error(code, err, f"is being written by another run (pid {child.pid}")
        assert not out.exists()
    finally:
        child.kill()
        child.wait()
    # a killed holder releases its lock: the next run proceeds
    code, _, err = run(capsys, "export", ckpt, "--out", out, "--formats", "onnx", "--quiet")
    assert code == 0, err
    assert (out / "manifest.json").is_file() and _leftovers(tmp_path, "artifacts") == []


def test_the_lock_is_reentrant_in_one_process_and_removed_after(tmp_path):
    target = tmp_path / "out"
    with writes.output_lock(target) as lock:
        with writes.output_lock(target):  # deploy holds it, and the export inside takes it again
            assert lock.is_file()
        assert lock.is_file()
    assert not lock.exists()


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EBUSY, errno.EDQUOT],
                         ids=errno.errorcode.get)
def test_a_write_error_mid_export_exits_2_and_leaves_nothing(tmp_path, capsys, monkeypatch, ckpt, err):
    from tinyio_export.export import torchscript

    def half_written(traced, path, metadata):
        Path(path).write_bytes(b"half a model")
        raise OSError(err, os.strerror(err), str(path))

    monkeypatch.setattr(torchscript, "save_torchscript", half_written)
    out = tmp_path / "artifacts"
    code, _, message = run(capsys, "export", ckpt, "--out", out, "--formats", "onnx,torchscript", "--quiet")
    one_line_error(code, message, os.strerror(err))
    assert not out.exists() and _leftovers(tmp_path, "artifacts") == []


def test_torchs_own_full_disk_error_is_a_write_error_too(tmp_path, capsys, monkeypatch, ckpt):
    from tinyio_export.export import torchscript

    def full(traced, path, metadata):
        raise RuntimeError("[enforce fail at inline_container.cc:664] . PytorchStreamWriter failed writing file "
                           "data/0: file write failed")

    monkeypatch.setattr(torchscript, "save_torchscript", full)
    out = tmp_path / "artifacts"
    code, _, message = run(capsys, "export", ckpt, "--out", out, "--formats", "torchscript", "--quiet")
    one_line_error(code, message, "PytorchStreamWriter failed writing file")
    assert not out.exists() and _leftovers(tmp_path, "artifacts") == []


def test_free_space_is_checked_before_any_work(tmp_path, capsys, monkeypatch, ckpt):
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(writes.shutil, "disk_usage", lambda path: usage(10 * 2**20, 9 * 2**20, 2**20))
    from tinyio_export.export import onnx as onnx_export

    monkeypatch.setattr(onnx_export, "export_onnx", lambda *a, **k: pytest.fail("the export started"))
    out = tmp_path / "artifacts"
    code, _, err = run(capsys, "export", ckpt, "--out", out, "--quiet")
    one_line_error(code, err, "not enough free space for")
    assert "MB free" in err and not out.exists() and _leftovers(tmp_path, "artifacts") == []


def test_the_estimate_covers_what_an_export_writes(ckpt):
    from tinyio_export.checkpoint import load_checkpoint
    from tinyio_export.export import estimate_export_bytes

    _, _, _, out, _ = small_export()
    written = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    assert estimate_export_bytes(load_checkpoint(ckpt).model) > 2 * written


def test_a_symlink_out_is_refused_before_any_work_and_kept(tmp_path, capsys, ckpt):
    _, src, _ = copy_export(tmp_path)
    link = tmp_path / "link"
    link.symlink_to(src)
    for force in ([], ["--force"]):
        code, _, err = run(capsys, "export", ckpt, "--out", link, "--formats", "onnx", "--quiet", *force)
        one_line_error(code, err, "is a symlink")
        assert link.is_symlink() and os.readlink(link) == str(src)
        assert _leftovers(tmp_path, "link") == []


def test_a_mount_point_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch, ckpt):
    out = tmp_path / "mnt"
    out.mkdir()
    real = os.path.ismount
    monkeypatch.setattr(writes.os.path, "ismount", lambda p: Path(p) == out or real(p))
    code, _, err = run(capsys, "export", ckpt, "--out", out, "--formats", "onnx", "--quiet", "--force")
    one_line_error(code, err, "is a mount point")
    assert list(out.iterdir()) == []


def test_an_unwritable_parent_is_refused_before_any_work(tmp_path, capsys, monkeypatch, ckpt):
    monkeypatch.setattr(writes.os, "access", lambda path, mode: False)
    code, _, err = run(capsys, "export", ckpt, "--out", tmp_path / "artifacts", "--formats", "onnx", "--quiet")
    one_line_error(code, err, "cannot write into")


def test_fuse_and_the_reports_leave_nothing_on_a_full_disk(tmp_path, capsys, monkeypatch, ckpt):
    from tinyio_export import checkpoint

    real_replace = os.replace

    def full(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))

    monkeypatch.setattr(checkpoint.os, "replace", full)
    code, _, err = run(capsys, "fuse", ckpt, "--out", tmp_path / "deploy.pt")
    one_line_error(code, err, "No space left on device")
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    monkeypatch.setattr(checkpoint.os, "replace", real_replace)

    from tinyio_export.writes import atomic_write_text

    monkeypatch.setattr(Path, "write_text", lambda self, text, encoding=None: (_ for _ in ()).throw(
        OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))))
    with pytest.raises(writes.OutputError, match="No space left on device"):
        atomic_write_text(tmp_path / "verify.xml", "<testsuites/>")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_verify_junit_and_report_write_errors_exit_2(tmp_path, capsys, monkeypatch):
    _, ckpt_path, _, out, _ = small_export()
    import importlib

    verify_module = importlib.import_module("tinyio_export.verify")

    class Report:  # verify itself is tested elsewhere: here only its writes
        passed = True

        def to_junit(self, path):
            from tinyio_export.writes import atomic_write_text

            atomic_write_text(path, "<testsuites/>")

    monkeypatch.setattr(verify_module, "verify", lambda *a, **k: Report())
    junit = tmp_path / "ro" / "verify.xml"
    junit.parent.mkdir()
    monkeypatch.setattr(writes.os, "access", lambda path, mode: Path(path) != junit.parent)
    code, _, err = run(capsys, "verify", ckpt_path, out, "--junit", junit)
    one_line_error(code, err, "cannot write into")
    code, _, err = run(capsys, "verify", ckpt_path, out, "--junit", tmp_path)
    one_line_error(code, err, "is a directory; give a file path")
    assert list(junit.parent.iterdir()) == []


def test_simulate_write_error_exits_2_and_leaves_no_sequence(tmp_path, capsys, monkeypatch):
    from tinyio_export.data import simulate

    real = simulate.write_sequence

    def full_after_one(path, **kwargs):
        if Path(path).name != "seq_000":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, **kwargs)

    monkeypatch.setattr(simulate, "write_sequence", full_after_one)
    out = tmp_path / "sim"
    code, _, err = run(capsys, "simulate", "--out", out, "--sequences", "2", "--minutes", "0.2")
    one_line_error(code, err, "No space left on device")
    assert sorted(p.name for p in out.iterdir()) == ["seq_000"]  # the finished one stays, nothing half-written


def test_train_write_errors_exit_2_and_leave_no_checkpoint_or_state(tmp_path, capsys, monkeypatch):
    from tinyio_export import train as train_module
    from tinyio_export.data.simulate import simulate_dataset

    data = tmp_path / "data"
    simulate_dataset(data, sequences=2, minutes=0.5, seed=5)

    def full(path, write):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(train_module, "atomic_write", full)
    out = tmp_path / "run" / "model.pt"
    out.parent.mkdir()
    code, _, err = run(capsys, "train", "--data", data, "--out", out, "--epochs", "1", "--max-batches", "1",
                       "--batch-size", "16", "--step", "50")
    one_line_error(code, err, "No space left on device")
    assert list(out.parent.iterdir()) == []
