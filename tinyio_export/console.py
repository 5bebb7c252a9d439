"""Terminal output shared by the commands: aligned tables, step timing, progress, and third-party output captured
(all on stderr except tables, which are the commands' output).

Progress is shown only while a step runs long: on a terminal a bar (`Progress`) or an in-place elapsed-time line
redrawn with a carriage return; elsewhere (CI logs, a pipe) a plain line now and then, never a carriage return.
`set_progress(False)` (the CLI's `--json`) turns both off; step lines are unaffected.

`captured(label)` runs a third-party call (a converter, an exporter) with file descriptors 1 and 2 and Python's
sys.stdout / sys.stderr sent to a log file: C++ libraries (TensorFlow, absl, XNNPACK) write to fd 2 directly,
so redirecting sys.stderr alone would miss them. One summary line says how many lines were captured and where
the full text is; `set_verbose(True)` (the CLI's `--verbose`) lets them through instead.
"""
from __future__ import annotations

import io
import os
import re
import sys
import tempfile
import textwrap
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Sequence, TextIO

HEARTBEAT_AFTER_S = 10.0  # a step silent this long shows its elapsed time (in place, on a terminal)
PLAIN_EVERY_S = 30.0  # off a terminal, at most one progress line this often
KEEP_LOGS = 20  # logs of captured output kept (one per process that captured any), the newest

_lock = threading.RLock()
_settings: dict[str, Any] = {"progress": True, "verbose": False}
_outer: TextIO | None = None  # where our own lines go while fds 1 and 2 are captured
_inplace = False  # an in-place (carriage-return) line is shown and must be cleared before the next line
_drawn = ""  # the in-place line shown
_last_output = time.monotonic()
_steps: list[tuple[str, float]] = []  # the running (non-quiet) steps, innermost last
_bars: list["Progress"] = []  # the progress bars being drawn: a step with a bar needs no heartbeat
_heartbeat: threading.Thread | None = None
_log_path: Path | None = None


def set_progress(enabled: bool) -> None:
    """Turn progress (bars, elapsed-time lines) on or off for this process (`--json` turns it off)."""
    _settings["progress"] = bool(enabled)


def set_verbose(enabled: bool) -> None:
    """Let third-party output through instead of capturing it (`--verbose`)."""
    _settings["verbose"] = bool(enabled)


@contextmanager
def settings(*, progress: bool, verbose: bool) -> Iterator[None]:
    """`set_progress` and `set_verbose` for the body (one command), restored after it."""
    before = dict(_settings)
    _settings.update(progress=bool(progress), verbose=bool(verbose))
    try:
        yield
    finally:
        _settings.update(before)


def _stream() -> TextIO:
    return _outer if _outer is not None else sys.stderr


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def _write(text: str) -> None:
    """Our own line(s) on stderr (or, while output is captured, on the stderr it had): clears an in-place line."""
    global _inplace, _last_output
    with _lock:
        stream = _stream()
        if _inplace:
            stream.write("\r\033[K")
            _inplace = False
        stream.write(text if text.endswith("\n") else text + "\n")
        stream.flush()
        _last_output = time.monotonic()


def _draw(line: str) -> None:
    """An in-place line (terminals only): redrawn over itself until the next `_write`."""
    global _inplace, _last_output, _drawn
    with _lock:
        if not (_inplace and line == _drawn):
            stream = _stream()
            stream.write("\r" + line + "\033[K")
            stream.flush()
            _drawn = line
        _inplace = True
        _last_output = time.monotonic()


def table(headers: Sequence[str], rows: Sequence[Sequence[object]], *, align: str | None = None) -> str:
    """A plain-text table; `align` is one char per column, 'l' or 'r' (default: first left, rest right)."""
    cells = [[str(h) for h in headers]] + [["" if c is None else str(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    align = align or "l" + "r" * (len(headers) - 1)

    def fmt(row: list[str]) -> str:
        return "  ".join(c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(row, widths, align)).rstrip()
    lines = [fmt(cells[0]), "  ".join("-" * w for w in widths)] + [fmt(r) for r in cells[1:]]
    return "\n".join(lines)


def footnotes(notes: Sequence[str], width: int = 110) -> str:
    """Notes under a table, one `* ` item each, wrapped to `width` with a hanging indent."""
    return "\n".join(textwrap.fill(n, width, initial_indent="* ", subsequent_indent="  ") for n in notes)


def info(message: str) -> None:
    _write(message)


# ------------------------------------------------------------------------------------------------ steps
def _beat() -> None:
    """The heartbeat thread: the innermost running step's elapsed time, when it has been silent a while."""
    while True:
        time.sleep(0.5)
        with _lock:
            if not _steps:
                continue
            if not _settings["progress"] or _bars:
                continue
            name, start = _steps[-1]
            now = time.monotonic()
            elapsed = time.perf_counter() - start
            if _isatty(_stream()):
                if _inplace or now - _last_output >= HEARTBEAT_AFTER_S:
                    _draw(f"  … {name}: {elapsed:.0f} s")
            elif now - _last_output >= PLAIN_EVERY_S:
                _write(f"  … {name}: still running, {elapsed:.0f} s")


def _start_heartbeat() -> None:
    global _heartbeat
    with _lock:
        if _heartbeat is None or not _heartbeat.is_alive():
            _heartbeat = threading.Thread(target=_beat, name="tinyio-export-progress", daemon=True)
            _heartbeat.start()


@contextmanager
def step(name: str, quiet: bool = False) -> Iterator[dict]:
    """Announce a step on stderr and report its time when it ends; yields a dict for a closing note.

    While it runs silent for `HEARTBEAT_AFTER_S`, its elapsed time is shown (module docstring)."""
    start = time.perf_counter()
    note: dict = {}
    if not quiet:
        _write(f"• {name} …")
        with _lock:
            _steps.append((name, start))
        _start_heartbeat()
    try:
        yield note
    except BaseException:
        if not quiet:
            _pop_step(name, start)
            _write(f"✗ {name} failed after {time.perf_counter() - start:.1f} s")
        raise
    note["seconds"] = time.perf_counter() - start
    if not quiet:
        _pop_step(name, start)
        extra = f" ({note['detail']})" if note.get("detail") else ""
        _write(f"✓ {name}: {note['seconds']:.1f} s{extra}")


def _pop_step(name: str, start: float) -> None:
    with _lock:
        if (name, start) in _steps:
            _steps.remove((name, start))


class Progress:
    """Progress through `total` units on stderr: a one-line bar on a terminal (redrawn only when it changes), a
    plain `label: done/total` line at most every `PLAIN_EVERY_S` elsewhere; nothing when disabled (enabled=False,
    or `set_progress(False)`)."""

    def __init__(self, total: int, label: str = "", *, enabled: bool | None = None) -> None:
        self.total, self.label, self.done = max(1, total), label, 0
        self.enabled = _settings["progress"] if enabled is None else (bool(enabled) and _settings["progress"])
        self.tty = _isatty(_stream())
        self.start = time.perf_counter()
        self._last = ""
        self._last_plain = time.monotonic()
        self._plain_lines = 0
        self.suffix = ""
        if self.enabled:
            with _lock:
                _bars.append(self)

    def update(self, n: int = 1, suffix: str | None = None) -> None:
        self.done += n
        if suffix is not None:
            self.suffix = suffix
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        if not self.tty:
            if time.monotonic() - self._last_plain >= PLAIN_EVERY_S and self.done < self.total:
                _write(f"  {self.label}: {self.done}/{self.total}, {elapsed:.0f} s {self.suffix}".rstrip())
                self._last_plain = time.monotonic()
                self._plain_lines += 1
            return
        frac = min(1.0, self.done / self.total)
        bar = "#" * int(frac * 30)
        line = f"{self.label} [{bar:<30}] {self.done}/{self.total} {elapsed:5.1f}s {self.suffix}"
        if line != self._last:
            _draw(line)
            self._last = line

    def close(self) -> None:
        if not self.enabled:
            return
        with _lock:
            if self in _bars:
                _bars.remove(self)
        if self.tty and self._last:
            _write(self._last)  # the final bar stays, as a line
        elif not self.tty and self._plain_lines:
            _write(f"  {self.label}: {self.done}/{self.total}, {time.perf_counter() - self.start:.0f} s")


# --------------------------------------------------------------------------------------- captured output
def log_path() -> Path:
    """This process's log of captured third-party output (one file, appended per capture)."""
    global _log_path
    if _log_path is None:
        root = Path(os.environ.get("TINYIO_CACHE_DIR") or Path.home() / ".cache" / "tinyio-export") / "logs"
        name = f"{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
        try:
            root.mkdir(parents=True, exist_ok=True)
            _log_path = root / name
            _log_path.touch()
            for old in sorted(root.glob("*.log"))[:-KEEP_LOGS]:  # the newest KEEP_LOGS runs' logs are kept
                old.unlink(missing_ok=True)
        except OSError:  # a read-only home: the temporary folder
            _log_path = Path(tempfile.gettempdir()) / f"tinyio-export-{name}"
    return _log_path


_CPP_LOG = re.compile(r"^(\[[\w.]+:\d+\]|[IWEF]\d{4} |WARNING: All log messages|INFO: )")
_PY_WARNING = re.compile(r"\b\w*Warning: ")


def summarize(text: str) -> str:
    """How many lines of each kind `text` holds: Python warnings, C++ library log lines, other."""
    lines = [line for line in text.splitlines() if line.strip()]
    warnings_ = sum(bool(_PY_WARNING.search(line)) for line in lines)
    cpp = sum(bool(_CPP_LOG.match(line)) for line in lines)
    kinds = [f"{warnings_} Python warning line(s)" if warnings_ else "",
             f"{cpp} library log line(s) (absl / glog / XNNPACK style)" if cpp else "",
             f"{len(lines) - warnings_ - cpp} other" if len(lines) - warnings_ - cpp else ""]
    return f"{len(lines)} line(s): " + ", ".join(k for k in kinds if k)


@contextmanager
def captured(label: str) -> Iterator[dict]:
    """Run the body with its output (fds 1 and 2, sys.stdout / sys.stderr) captured (module docstring); then one
    summary line, when anything was written, naming `log_path()`, which holds the full text. On an error the last
    captured lines are shown too. Yields a dict that gets `text` (what was captured). Nested: the outer one
    captures."""
    global _outer
    result: dict = {"text": ""}
    if _settings["verbose"] or _outer is not None:
        yield result
        return
    sys.stdout.flush()
    sys.stderr.flush()
    log = tempfile.TemporaryFile()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    py_out, py_err = sys.stdout, sys.stderr
    try:
        bound_to_fd2 = py_err.fileno() == 2
    except (AttributeError, ValueError, io.UnsupportedOperation):
        bound_to_fd2 = False
    own = os.fdopen(os.dup(saved[2]), "w", buffering=1, encoding="utf-8", errors="replace") if bound_to_fd2 else None
    catch = open(os.dup(log.fileno()), "w", buffering=1, encoding="utf-8", errors="replace")
    failed = False
    with _lock:
        _outer = own if own is not None else py_err
        for fd in (1, 2):
            os.dup2(log.fileno(), fd)
        sys.stdout = sys.stderr = catch
    try:
        yield result
    except BaseException:
        failed = True
        raise
    finally:
        with _lock:
            catch.flush()
            sys.stdout, sys.stderr = py_out, py_err
            for fd in (1, 2):
                os.dup2(saved[fd], fd)
                os.close(saved[fd])
            _outer = None
        catch.close()
        if own is not None:
            own.close()
        log.seek(0)
        text = log.read().decode("utf-8", errors="replace")
        log.close()
        result["text"] = text
        if text.strip():
            _report_captured(label, text, failed)


def _report_captured(label: str, text: str, failed: bool) -> None:
    path = log_path()
    try:
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"==== {label} ({time.strftime('%Y-%m-%d %H:%M:%S')}) ====\n{text.rstrip()}\n\n")
        where = str(path)
    except OSError as exc:
        where = f"not kept ({exc.strerror or exc})"
    _write(f"    {label}: third-party output captured, {summarize(text)}; full text: {where} (--verbose shows it)")
    if failed:
        tail = [line for line in text.splitlines() if line.strip()][-10:]
        _write("\n".join(f"      | {line}" for line in tail))
