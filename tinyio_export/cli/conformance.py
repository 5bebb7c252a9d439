"""`tinyio-export conformance check`: an app's port of the streaming pipeline against an export's conformance kit.

The comparison is the torch-free runtime's (`tinyio_runtime.conformance`), so a developer without torch runs the
same check as `python -m tinyio_runtime.conformance check OUTPUTS --kit DIR`."""

from __future__ import annotations

import argparse

from tinyio_runtime import conformance as rc


def run(args: argparse.Namespace) -> int:
    """Compare the port's outputs with the kit; 0 conforms, 1 differs, 2 unusable input."""
    return rc.run_check(args)


NAME = "conformance"
HELP = "check an app's port of the streaming pipeline against an export's conformance kit"
DESCRIPTION = (
    "Compare what a port produced on a phone (per-window outputs for the golden windows and/or "
    "the trajectory of the kit's stream) with the kit. Exit 0 conforms, 1 differs (the first "
    "differing sample named), 2 unusable input."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `conformance`."""
    sub = p.add_subparsers(dest="conformance_command", metavar="ACTION", required=True)
    check = sub.add_parser(
        "check",
        help="compare a port's outputs with the kit",
        description='OUTPUTS: JSON {"windows": {precision: [[vx, vy], ...]}, "trajectory": '
        "{precision: [[t, x, y], ...]}} or CSV (precision,window,vx,vy | t,x,y | "
        "precision,t,x,y); docs/streaming-contract.md.",
    )
    rc.add_check_arguments(check)
    check.set_defaults(func=run)
