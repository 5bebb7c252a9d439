"""`tinyio-export`: one module per command, each registered the same way: `NAME`, `HELP`, `DESCRIPTION`,
`add_arguments(parser)` and `run(args)`, which does the work and returns the exit code; no argparse anywhere else
in the package.

Exit codes: 0 success, 1 a check failed (budget, parity), 2 unusable input (missing or unreadable files).
The commands import their heavy libraries (torch) inside `run`, so `--help` and argument errors stay fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

from .. import console
from .._version import __version__
from ..budget import BudgetError
from ..checkpoint import CheckpointError
from ..export import ExportInputError
from ..util.errors import EXIT_UNUSABLE, UsageError
from ..verify import VerifyInputError
from ..writes import OutputError, describe_write_error, is_write_error
from . import calibrate_speed, conformance, deploy, evaluate, export, fuse, profile, simulate, train, verify
from .args import OneLineParser

# In help order.
COMMANDS: tuple[Any, ...] = (
    profile,
    fuse,
    calibrate_speed,
    simulate,
    train,
    evaluate,
    deploy,
    export,
    verify,
    conformance,
)

# Errors that mean "this input cannot be used": one line, exit 2, never a traceback. OSError covers an
# unwritable or read-only --out, a directory given for a file (--junit DIR, --out DIR), a full disk.
_UNUSABLE: tuple[type[BaseException], ...] = (
    CheckpointError,
    BudgetError,
    ExportInputError,
    VerifyInputError,
    UsageError,
    OutputError,
    FileNotFoundError,
    FileExistsError,
    OSError,
)


# The optional extras (pyproject.toml's optional-dependencies) and the formats each adds; without one its formats
# are skipped, and named in the manifest's `skipped` (docs/export.md).
EXTRAS = (
    ("litert", "LiteRT (TensorFlow Lite) .tflite, fp32 and int8 (formats litert, litert-int8)"),
    ("executorch", "ExecuTorch .pte with the XNNPACK delegate (format executorch)"),
    ("coreml", "Core ML .mlpackage, fp32 and fp16 (coreml, coreml-fp16; run on macOS only)"),
)
EXTRAS_HELP = ("The base install writes ONNX, ORT, TorchScript, lite, mobile, int8 and fp16.\n"
               "Optional formats need an extra, installed from the repository's root (without it,\n"
               "they are skipped and named in manifest.json's `skipped`):\n" + "".join(
                   f'  {what}:\n    pip install -c constraints.txt -e ".[{name}]"\n' for name, what in EXTRAS))
# Commands that export or run the optional formats: they get the extras in their --help and `--verbose`.
_FORMAT_COMMANDS = ("export", "deploy", "verify")


def build_parser() -> OneLineParser:
    """The `tinyio-export` parser with every command of COMMANDS."""
    parser = OneLineParser(
        prog="tinyio-export",
        description="Export a trained TinyIO inertial-odometry network to phones, verify it, profile it.",
        epilog=EXTRAS_HELP + "Exit codes: 0 ok, 1 a check failed, 2 unusable input.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS:
        extra = command.NAME in _FORMAT_COMMANDS
        p = sub.add_parser(command.NAME, help=command.HELP, description=command.DESCRIPTION,
                           epilog=EXTRAS_HELP if extra else None)
        command.add_arguments(p)
        if extra:
            p.add_argument("--verbose", action="store_true",
                           help="let the converters' own output (TensorFlow, absl, torch warnings) through instead "
                                "of capturing it into a log file named on stderr")
        p.set_defaults(func=command.run)
    return parser


def _one_line(exc: BaseException) -> str:
    """An error as one line: an OSError as `strerror: filename`, anything else its first line."""
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.strerror or exc}: {exc.filename}"
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run `tinyio-export` with `argv` (default: the process arguments); returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        # progress (bars, elapsed-time lines) is off under --json; --verbose lets third-party output through
        with console.settings(progress=not getattr(args, "json", False), verbose=getattr(args, "verbose", False)):
            return int(args.func(args))
    except _UNUSABLE as exc:
        print(f"tinyio-export: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_UNUSABLE
    except RecursionError:  # a JSON file (manifest, config) nested thousands deep: Python's parser gives up
        print("tinyio-export: error: an input file is nested too deeply to read (RecursionError)", file=sys.stderr)
        return EXIT_UNUSABLE
    except OSError as exc:  # a disk that refused a write outside the guarded outputs: still one line
        if not is_write_error(exc):
            raise
        print(f"tinyio-export: error: {describe_write_error(exc, Path(exc.filename or '.'))}", file=sys.stderr)
        return EXIT_UNUSABLE
    except KeyboardInterrupt:
        print("tinyio-export: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
