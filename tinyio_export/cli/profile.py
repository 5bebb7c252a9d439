"""`tinyio-export profile`: params, FLOPs and peak memory beside the paper's Table I."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..onnx_profile import OnnxProfileError, format_onnx_profile_report, onnx_profile_report
from ..profiling_report import format_profile_report, profile_report
from ..util.errors import EXIT_CHECK_FAILED, EXIT_OK, UsageError
from .args import add_window_argument, dump_json

NAME = "profile"
HELP = "params, FLOPs and peak memory beside the paper's budget"
DESCRIPTION = (
    "Params, FLOPs (thop-style) and peak memory of the training and deploy "
    "forms, beside the paper's Table I. Exits 1 when the deploy model is over budget."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `profile`."""
    p.add_argument("checkpoint", nargs="?", help="checkpoint (.pt/.pth); default: the bundled demo checkpoint")
    p.add_argument(
        "--arch",
        choices=["tinyio", "r-resnet"],
        help="profile the paper's layout (random weights) instead of a checkpoint",
    )
    p.add_argument("--budget", help="budget TOML (default: models/<arch>/budget.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_window_argument(p)


def run(args: argparse.Namespace) -> int:
    """Print the profile of a checkpoint (or an .onnx/.ort) beside the budget; exit 1 over it."""
    if args.checkpoint and Path(args.checkpoint).suffix.lower() in (".onnx", ".ort"):
        try:
            report = onnx_profile_report(args.checkpoint, budget_path=args.budget)
        except OnnxProfileError as exc:
            raise UsageError(str(exc)) from None
        if args.json:
            dump_json(report)
        else:
            print(format_onnx_profile_report(report))
        return EXIT_OK if report["within_budget"] else EXIT_CHECK_FAILED
    report = profile_report(args.checkpoint, arch=args.arch, budget_path=args.budget, window=args.window)
    if args.json:
        dump_json(report)
    else:
        print(format_profile_report(report))
    return EXIT_OK if report["within_budget"] else EXIT_CHECK_FAILED
