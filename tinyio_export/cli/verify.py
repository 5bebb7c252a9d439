"""`tinyio-export verify`: parity, hashes and budget of every artifact in an export folder; made for CI."""

from __future__ import annotations

import argparse
from typing import Any

from .. import console
from ..checkpoint import load_checkpoint
from ..export.formats import DEFAULT_REQUIRED
from ..util.errors import EXIT_CHECK_FAILED, EXIT_OK, UsageError
from ..verify import VerifyInputError, verify
from ..verify_rules import INT8_TRAJECTORY_FACTOR, TRAJECTORY_SECONDS
from ..writes import atomic_write_text, refuse_overlaps
from .args import add_window_argument, finite_float, int_at_least, output_file


def run(args: Any) -> int:
    """Verify the export folder against the checkpoint; exit 0 passed, 1 a check failed."""
    refuse_overlaps({"--junit": args.junit, "--report": args.report},
                    {"the checkpoint": args.checkpoint, "the artifact folder it checks": args.artifact_dir,
                     "the data": args.data, "the budget": args.budget})
    for flag, path in (("--junit", args.junit), ("--report", args.report)):
        if path:
            output_file(path, flag, parent_made=True)  # a directory is refused before the checks run, not after
    checkpoint = load_checkpoint(args.checkpoint, window=args.window) if args.window is not None else args.checkpoint
    try:
        # the runtimes' own logs while the files load and run (XNNPACK, LiteRT, ExecuTorch): captured, summarised
        with console.captured("verify"):
            report = verify(
                checkpoint,
                args.artifact_dir,
                data=args.data,
                budget=args.budget,
                windows=args.windows,
                trajectory_seconds=args.seconds,
                threads=args.threads,
                progress=not args.json,
                require=args.require,
                fresh_seed=args.fresh_seed,
            )
    except VerifyInputError as exc:
        raise UsageError(str(exc)) from None
    if args.junit:
        report.to_junit(args.junit)
    if args.report:
        atomic_write_text(args.report, report.to_markdown())
    if args.json:
        print(report.to_json())
    else:
        print(report.format_table())
    return EXIT_OK if report.passed else EXIT_CHECK_FAILED


NAME = "verify"
HELP = "parity (tensors, trajectories), file hashes and budget of every exported artifact"
DESCRIPTION = (
    "Compare every artifact of an export folder with what the checkpoint exports to (a fresh export, by "
    "content: the folder and its manifest are claims), and run it in its own runtime against the checkpoint: "
    "velocities on real windows and edge cases (float32 and float64 references), on windows drawn for this run "
    "at batch 1, 2 and 32, ATE/RTE/PDE of reconstructed trajectories; regenerate the reference inputs, operator "
    "config and conformance kit; and check the deploy model's budget. "
    "Exit 0 all passed, 1 a check failed, 2 unusable input."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `verify`."""
    p.add_argument("checkpoint", help="the checkpoint the artifacts were exported from (.pt/.pth)")
    p.add_argument("artifact_dir", help="the export folder (holds manifest.json)")
    p.add_argument("--data", help="RoNIN-layout sequences (default: the bundled synthetic held-out sequences)")
    p.add_argument("--budget", help="budget TOML (default: models/<arch>/budget.toml)")
    p.add_argument(
        "--windows", type=int_at_least(1), default=256, help="real windows in the tensor check (default 256)"
    )
    p.add_argument(
        "--seconds",
        type=finite_float(0.0, inclusive_low=True),
        default=TRAJECTORY_SECONDS,
        help=f"seconds of data per artifact in the trajectory check (default {TRAJECTORY_SECONDS:g}; an int8 file "
             f"gets {INT8_TRAJECTORY_FACTOR} x as much: its error is noise)",
    )
    p.add_argument(
        "--threads", type=int_at_least(1, 1024), default=1, help="torch threads (1 is fastest on a shared 2-core CPU)"
    )
    p.add_argument(
        "--require",
        metavar="FORMATS",
        help="formats the folder must hold, a comma list, 'all' or 'none' (default: every format the "
        f"exporter always writes: {','.join(DEFAULT_REQUIRED)})",
    )
    p.add_argument(
        "--fresh-seed",
        type=int_at_least(0, 2**32 - 1),
        metavar="N",
        help="seed of the windows drawn for this run (default: a new one each run, printed in the report: give "
        "it to reproduce a failure)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--junit", metavar="FILE", help="write a JUnit XML file (for CI test reporters)")
    p.add_argument("--report", metavar="FILE.md", help="write a Markdown report")
    add_window_argument(p)
