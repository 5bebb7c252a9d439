"""Progress and captured third-party output (tinyio_export.console)."""
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import tomllib

from tinyio_export import console
from tinyio_export.cli import main

# console.py alone, loaded by path: the package's import (torch) would make these subprocesses slow
_CAPTURING = textwrap.dedent(f"""
    import importlib.util, os, sys, warnings
    spec = importlib.util.spec_from_file_location("console", {console.__file__!r})
    console = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(console)
    console.info("before")
    with console.captured("converter") as got:
        os.write(2, b"I0000 00:00:1797888793.348160 flatbuffer_export.cc:4410] from C++ on fd 2\\n")
        os.write(1, b"[cpuinfo_utils.cpp:71] on fd 1\\n")
        print("WARNING:root:Your model is converted in training mode.", file=sys.stderr)
        warnings.warn("a FutureWarning nobody can act on", FutureWarning)
        console.info("    our own progress line")
    print("captured:", len(got["text"].splitlines()))
    print("log:", console.log_path())
    with console.captured("quiet converter"):
        pass
    console.info("after")
""")


def test_captured_output_is_one_summary_line_and_kept_in_a_log(tmp_path):
    proc = subprocess.run([sys.executable, "-c", _CAPTURING], capture_output=True, text=True, check=True,
                          env={"TINYIO_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"})
    err = proc.stderr.splitlines()
    assert err[0] == "before" and err[1] == "    our own progress line" and err[-1] == "after"
    summary = err[2]
    assert summary.startswith("    converter: third-party output captured, ")
    assert "library log line(s)" in summary and "Python warning line(s)" in summary and "--verbose" in summary
    assert len(err) == 4  # nothing else: the empty capture says nothing
    assert "captured: 4" in proc.stdout
    log = next(line.split(": ", 1)[1] for line in proc.stdout.splitlines() if line.startswith("log:"))
    assert log in summary and log.startswith(str(tmp_path))
    text = open(log).read()
    assert "from C++ on fd 2" in text and "on fd 1" in text and "training mode" in text and "FutureWarning" in text


def test_verbose_lets_the_output_through(tmp_path):
    script = _CAPTURING.replace('console.info("before")', 'console.set_verbose(True); console.info("before")')
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                          env={"TINYIO_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert "from C++ on fd 2" in proc.stderr and "third-party output captured" not in proc.stderr


def test_a_failure_inside_a_capture_shows_its_last_lines(capsys):
    try:
        with console.captured("failing converter"):
            print("the converter's last words", file=sys.stderr)
            raise RuntimeError("conversion failed")
    except RuntimeError:
        pass
    err = capsys.readouterr().err
    assert "failing converter: third-party output captured" in err and "| the converter's last words" in err


def test_progress_off_a_terminal_is_occasional_plain_lines(capsys, monkeypatch):
    monkeypatch.setattr(console, "PLAIN_EVERY_S", 0.0)
    bar = console.Progress(3, "walks")
    for _ in range(3):
        bar.update(1)
    bar.close()
    err = capsys.readouterr().err
    assert "\r" not in err and "walks: 1/3" in err and "walks: 3/3" in err
    with console.settings(progress=False, verbose=False):  # --json
        bar = console.Progress(3, "walks")
        bar.update(3)
        bar.close()
    assert capsys.readouterr().err == ""


def test_a_long_silent_step_says_it_is_still_running(capsys, monkeypatch):
    monkeypatch.setattr(console, "PLAIN_EVERY_S", 0.3)
    # the module's state as a fresh command has it (earlier tests run commands with --json, or leave a bar)
    monkeypatch.setattr(console, "_bars", [])
    monkeypatch.setattr(console, "_steps", [])
    monkeypatch.setattr(console, "_outer", None)
    monkeypatch.setitem(console._settings, "progress", True)
    with console.step("a long conversion"):
        time.sleep(1.6)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "• a long conversion …" and lines[-1].startswith("✓ a long conversion: ")
    assert any(line.startswith("  … a long conversion: still running") for line in lines[1:-1])
    assert not any("\r" in line for line in lines)
    with console.settings(progress=False, verbose=False):
        with console.step("a long conversion"):
            time.sleep(1.0)
    assert "still running" not in capsys.readouterr().err


def test_help_names_every_optional_extra_with_its_install_command(capsys):
    extras = set(tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
                 ["project"]["optional-dependencies"]) - {"dev"}
    for argv in (["--help"], ["export", "--help"], ["deploy", "--help"], ["verify", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        out = capsys.readouterr().out
        for extra in extras:
            assert f'pip install -c constraints.txt -e ".[{extra}]"' in out, (argv, extra)
        assert "LiteRT" in out
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    for extra in extras:
        assert f'pip install -c constraints.txt -e ".[{extra}]"' in readme, extra


def test_only_the_newest_logs_are_kept(tmp_path, monkeypatch):
    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(console.KEEP_LOGS + 5):
        (logs / f"20260101-0000{i:02d}-1.log").write_text("old")
    monkeypatch.setenv("TINYIO_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(console, "_log_path", None)
    path = console.log_path()
    kept = sorted(p.name for p in logs.glob("*.log"))
    assert path.name in kept and len(kept) == console.KEEP_LOGS and "20260101-000000-1.log" not in kept
