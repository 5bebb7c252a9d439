"""The CLI's argument types and output checks: every command parses the same way and refuses bad input
before any work, in one line (UsageError, exit 2)."""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path
from typing import Any, Callable

from ..limits import MAX_WINDOW
from ..util.errors import EXIT_UNUSABLE, UsageError


class HelpFormatter(argparse.HelpFormatter):
    """argparse's, but a text with line breaks (the extras and their install commands) keeps its lines."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text:
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (`prog: error: ...`, exit 2), like every other refusal."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_UNUSABLE, f"{self.prog}: error: {message} (see --help)\n")


def int_at_least(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high] (high: no bound when None)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(
                f"must be >= {low}" + (f" and <= {high}" if high is not None else "") + f", got {value}"
            )
        return value

    return parse


def finite_float(low: float, high: float | None = None, *, inclusive_low: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number above `low` (or at least it, inclusive_low) and at most `high`."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        above = value >= low if inclusive_low else value > low
        if not math.isfinite(value) or not above or (high is not None and value > high):
            bound = (">= " if inclusive_low else "> ") + f"{low:g}" + (f" and <= {high:g}" if high is not None else "")
            raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text}")
        return value

    return parse


def _writable(existing: Path, flag: str, out: Path) -> None:
    try:  # a real write, not os.access: a read-only mount refuses root too, and root passes every access check
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise UsageError(f"{flag} {out}: cannot write in {existing} ({exc.strerror or exc})") from None


def _nearest_existing(path: Path) -> Path:
    return next(p for p in (path, *path.parents) if p.exists())


def output_file(path: str | Path, flag: str, *, parent_made: bool = False) -> Path:
    """`path` as a file to write, checked before any work is done (UsageError): not a directory, its folder
    there (unless the command makes it: `parent_made`) and writable."""
    out = Path(path)
    if out.is_dir():
        raise UsageError(f"{flag} {out} is a directory; give a file path")
    if not parent_made and not out.parent.is_dir():
        raise UsageError(f"{flag} {out}: folder {out.parent} does not exist")
    existing = _nearest_existing(out.absolute().parent)
    if not existing.is_dir():
        raise UsageError(f"{flag} {out}: {existing} is not a folder")
    _writable(existing, flag, out)
    return out


def new_output_file(path: str | Path, flag: str, force: bool) -> Path:
    """`output_file` for a file the command makes (its folder too), refused when it exists unless `force`."""
    out = output_file(path, flag, parent_made=True)
    if out.exists() and not force:
        raise UsageError(f"{out} exists; pass --force to overwrite it")
    return out


def output_folder(path: str | Path, flag: str) -> Path:
    """`path` as a folder to write into, checked before any work is done: not a file, and writable."""
    out = Path(path)
    existing = _nearest_existing(out.absolute())
    if not existing.is_dir():
        raise UsageError(f"{flag} {out}: {existing} is a file, not a folder")
    _writable(existing, flag, out)
    return out


def add_window_argument(p: argparse.ArgumentParser) -> None:
    """`--window N`: the window length of a checkpoint that does not say it."""
    p.add_argument(
        "--window",
        type=int_at_least(2, MAX_WINDOW),
        metavar="N",
        help="window length of a checkpoint without our config (default: RoNIN's config.json beside "
        "it or above checkpoints/, else inferred from the head; ambiguous is refused)",
    )


def add_file_output_arguments(p: argparse.ArgumentParser) -> None:
    """`--force`, `--json` and `--window N`: what every command that writes one checkpoint file takes."""
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_window_argument(p)


def dump_json(obj: Any) -> None:
    """Print `obj` as indented JSON (what `--json` prints)."""
    print(json.dumps(obj, indent=2, sort_keys=False, default=str))


def format_list(values: list[str] | None) -> list[str] | None:
    """`--formats` values, names or comma lists, flattened (None when not given)."""
    return [f for part in values for f in part.split(",") if f] if values else None
