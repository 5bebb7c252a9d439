"""`tinyio-export deploy`: the whole job: checkpoint -> verified phone artifacts + report."""

from __future__ import annotations

import argparse

from ..export import export_inputs
from ..pipeline import deploy
from ..report import format_terminal
from ..util.errors import EXIT_CHECK_FAILED, EXIT_OK
from ..writes import refuse_overlaps
from .args import add_window_argument, dump_json, finite_float, format_list

NAME = "deploy"
HELP = "the whole job: checkpoint -> verified phone artifacts + report"
DESCRIPTION = (
    "Load, fuse and fold, export every format (int8 calibrated), verify every "
    "artifact, profile against the budget, replay held-out sequences through "
    "tinyio_runtime, and write report.html / report.md. Exit codes as verify."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `deploy`."""
    p.add_argument("checkpoint", nargs="?", help="checkpoint; default: the bundled demo checkpoint")
    p.add_argument("--out", default="artifacts", help="output folder (default: artifacts)")
    p.add_argument("--data", help="held-out RoNIN-layout sequences (default: the bundled synthetic held-out split)")
    p.add_argument("--calib", help="int8 calibration sequences (default: the bundled calibration split)")
    p.add_argument("--formats", nargs="+", help="formats to export (default: all installed)")
    p.add_argument(
        "--replay-seconds",
        type=finite_float(0.0, inclusive_low=True),
        default=20.0,
        help="seconds of each held-out sequence to stream",
    )
    p.add_argument(
        "--check-seconds",
        type=finite_float(0.0, inclusive_low=True),
        default=60.0,
        help="seconds of each held-out sequence for the int8 criterion, verify and the plots",
    )
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--json", action="store_true")
    add_window_argument(p)


def run(args: argparse.Namespace) -> int:
    """Run the whole deploy job and print its tables; exit 1 when a check failed."""
    refuse_overlaps({"--out": args.out}, export_inputs(args.checkpoint, args.calib, args.data))
    formats = format_list(args.formats)
    result = deploy(
        args.checkpoint,
        args.out,
        data=args.data,
        calib=args.calib,
        formats=formats,
        force=args.force,
        replay_seconds=args.replay_seconds,
        check_seconds=args.check_seconds,
        window=args.window,
    )
    if args.json:
        dump_json({k: v for k, v in result.items()})
    else:
        print()
        print(format_terminal(result))
        print()
        for line in result["failures"]:
            print(f"FAILED  {line}")
        verdict = "PASSED" if result["passed"] else "FAILED"
        print(
            f"{verdict} in {result['total_seconds']:.0f} s. Report: {result['files']['html']} "
            f"(and report.md); artifacts and manifest.json in {args.out}/"
        )
    return EXIT_OK if result["passed"] else EXIT_CHECK_FAILED
