"""Writing the tools' outputs safely: one writer per output, no leftovers from killed runs, no half-written files.

Every command that writes (export, deploy, fuse, train, simulate, verify's reports) goes through
`guarded_output(target, ...)`, which, before any work:

* (called by each command first, `refuse_overlaps`) refuses an output that is, contains or lies inside one of
  the command's inputs or the folder it checks (`export d/my.pt --out d --force` would delete the checkpoint);
* refuses a target that is a symlink or a mount point (the finished output is renamed into place, which
  would replace the link by a folder or fail with EBUSY after all the work), or whose folder is not
  writable;
* takes a lock on the target (`.<name>.lock` beside it, `fcntl.flock`, so a killed holder releases it):
  a second writer fails at once with `OutputError` naming the holder, never overwrites silently;
* with the lock held, removes the staging that killed runs left beside the target (`.<name>.partial-*`,
  `.<name>.old-*`, `.<name>.*.tmp`): no live run can own them, since a live run holds the lock;
* checks the free space against an estimate of what the command writes;

and while the work runs, turns a write error (ENOSPC, EDQUOT, EROFS, EACCES, EPERM, EBUSY, EIO, and torch's
"PytorchStreamWriter failed writing file") into one `OutputError` line. The callers stage into temporary
names and clean them up on any error, so nothing is left behind (`checkpoint.atomic_write`).
"""
from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import os
import shutil
import socket
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator, Mapping

from tinyio_runtime.overlap import overlap_problem

from .util.files import atomic_write

LOCK_SUFFIX = ".lock"
MB = 2 ** 20
# errno values that mean "this output cannot be written here", not a bug of ours
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EBUSY,
                          errno.EIO, errno.EXDEV, errno.EFBIG})
_WRITE_ERROR_TEXTS = ("no space left on device", "disk quota exceeded", "read-only file system",
                      "failed writing file", "file too large")
_HELD: dict[str, list] = {}  # lock path -> [fd, depth]: one process may re-enter its own lock (deploy -> export)


class OutputError(Exception):
    """An output that cannot be written (busy, full, read-only, a symlink or mount point): exit code 2."""


def staging_patterns(name: str) -> list[str]:
    """Glob patterns (in the target's parent) of what an interrupted write of `name` can leave behind."""
    return [f".{name}.partial-*", f".{name}.old-*", f".{name}.*.tmp"]


def is_write_error(exc: BaseException) -> bool:
    """True for errors that mean the disk refused a write (full, read-only, denied, busy), whatever raised them."""
    if isinstance(exc, OutputError):
        return True
    if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
        return True
    text = str(exc).lower()
    return isinstance(exc, (OSError, RuntimeError)) and any(t in text for t in _WRITE_ERROR_TEXTS)


def describe_write_error(exc: BaseException, target: Path) -> str:
    """One line for a write error: what could not be written and why."""
    if isinstance(exc, OutputError):
        return str(exc)
    if isinstance(exc, OSError) and exc.errno is not None:
        reason = os.strerror(exc.errno)
        where = exc.filename or target
    else:
        lines = str(exc).strip().splitlines()
        reason, where = (lines[0][:200] if lines else type(exc).__name__), target
    return f"cannot write {target}: {reason} ({where}); nothing was written"


def refuse_overlaps(outputs: Mapping[str, str | os.PathLike | None],
                    inputs: Mapping[str, str | os.PathLike | None]) -> None:
    """OutputError (exit 2, one line) when an output is, contains or lies inside an input or another output.

    The one rule every command applies before any work (`tinyio_runtime.overlap`, which `tinyio-reckon` uses
    too): `outputs` flag -> path, `inputs` what it is -> path; None values are options not given.
    """
    problem = overlap_problem(outputs, inputs)
    if problem is not None:
        raise OutputError(problem)


def check_output_path(target: Path, *, directory: bool, in_place: bool = False) -> None:
    """Refuse, before any work, an output that cannot be written (OutputError, one line).

    `in_place`: the command writes inside the folder `target` (simulate) instead of renaming a finished
    output onto it, so a symlink or a mount point there is fine; otherwise both are refused.
    """
    if in_place and target.is_dir():
        if not os.access(target, os.W_OK | os.X_OK):
            raise OutputError(f"cannot write into {target}: "
                              f"{'read-only file system' if _read_only(target) else 'permission denied'}")
        return
    if target.is_symlink():
        raise OutputError(f"{target} is a symlink (to {os.readlink(target)}); give the real path: the output is "
                          "renamed into place, which would replace the link")
    if target.exists():
        if os.path.ismount(target):
            raise OutputError(f"{target} is a mount point; give a folder inside it (the output is renamed into place)")
        if directory and not target.is_dir():
            raise OutputError(f"{target} exists and is not a directory")
        if not directory and target.is_dir():
            raise OutputError(f"{target} is a directory; give a file path")
    parent = _existing_ancestor(target.parent)
    if not parent.is_dir():
        raise OutputError(f"{parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        reason = "read-only file system" if _read_only(parent) else "permission denied"
        raise OutputError(f"cannot write into {parent}: {reason}")


def _existing_ancestor(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _read_only(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def lock_path(target: Path, inside: bool = False) -> Path:
    """The lock file of `target`: beside it, or (for a folder written in place) inside it."""
    return target / f".tinyio-export{LOCK_SUFFIX}" if inside else target.parent / f".{target.name}{LOCK_SUFFIX}"


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
        return (f"pid {info.get('pid')} on {info.get('host')}, `{info.get('command')}`, "
                f"since {info.get('started_utc')}")
    except (OSError, ValueError, AttributeError):
        return "another process"


@contextmanager
def output_lock(target: str | os.PathLike, inside: bool = False) -> Iterator[Path]:
    """Hold the lock on `target` (re-entrant within this process); OutputError at once when another run holds it.

    `inside`: keep the lock file inside the folder `target` (written in place: its parent may be read-only).
    """
    target = Path(os.path.abspath(target))
    path = lock_path(target, inside)
    key = str(path)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield path
        finally:
            _HELD[key][1] -= 1
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputError(f"{target} is being written by another run ({_holder(path)}); wait for it to "
                              f"finish or stop it (lock {path.name})") from None
        try:  # the holder before us may have removed the file after we opened it: lock the current one
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    holder = {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join([Path(sys.argv[0]).name,
              *sys.argv[1:]])[:300], "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    os.ftruncate(fd, 0)
    os.write(fd, json.dumps(holder).encode())
    _HELD[key] = [fd, 1]
    try:
        yield path
    finally:
        del _HELD[key]
        try:
            os.unlink(path)
        except OSError:
            pass
        os.close(fd)


def remove_stale(parent: Path, patterns: Iterable[str]) -> list[Path]:
    """Remove what killed runs left in `parent` (files or folders matching `patterns`); call with the lock held."""
    removed = []
    if not parent.is_dir():
        return removed
    for pattern in patterns:
        for path in parent.glob(pattern):
            if path.name.endswith(LOCK_SUFFIX):  # a lock file is never staging: removing a held one breaks the lock
                continue
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def check_free_space(target: Path, needed_bytes: int) -> None:
    """OutputError when the file system of `target` has less free space than `needed_bytes` (an estimate)."""
    where = _existing_ancestor(target.parent)
    free = shutil.disk_usage(where).free
    if free < needed_bytes:
        raise OutputError(f"not enough free space for {target}: needs about {needed_bytes / MB:.0f} MB, "
                          f"{free / MB:.0f} MB free on {where}")


@contextmanager
def guarded_output(target: str | os.PathLike, *, directory: bool, needed_bytes: int = 0,
                   stale: Iterable[str] | None = None, stale_in: str | os.PathLike | None = None,
                   in_place: bool = False) -> Iterator[Path]:
    """Check, lock and clean the output `target`, check its free space, and turn write errors into OutputError.

    `stale`: glob patterns of leftovers to remove once the lock is held, in `stale_in` (default: the target's
    parent; the default patterns are `staging_patterns(target.name)`); `in_place` as in check_output_path.
    Yields the target as a Path.
    """
    target = Path(target)
    check_output_path(target, directory=directory, in_place=in_place)
    if in_place:
        target.mkdir(parents=True, exist_ok=True)
    with output_lock(target, inside=in_place):
        remove_stale(Path(stale_in) if stale_in is not None else target.parent,
                     staging_patterns(target.name) if stale is None else stale)
        if needed_bytes:
            check_free_space(target, needed_bytes)
        try:
            yield target
        except Exception as exc:
            if is_write_error(exc):
                raise OutputError(describe_write_error(exc, target)) from None
            raise


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write a text file (UTF-8) under the guard above and atomically: a report, a JUnit file."""
    path = Path(path)
    with guarded_output(path, directory=False, needed_bytes=len(text.encode()) + MB):
        return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
