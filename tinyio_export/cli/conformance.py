"""`tinyio-export conformance check`: an app's port of the streaming pipeline against an export's conformance kit.

The comparison is the torch-free runtime's (`tinyio_runtime.conformance`), so a developer without torch runs the
same check as `python -m tinyio_runtime.conformance check OUTPUTS --kit DIR`."""

from __future__ import annotations

import argparse
import sys

from tinyio_runtime import conformance as rc


def run(args: argparse.Namespace) -> int:
    """Compare the port's outputs with the kit; 0 conforms, 1 differs, 2 unusable input."""
    return rc.run_check(args)


def run_noise(args: argparse.Namespace) -> int:
    """Print how far ONNX Runtime configurations running each kit file are from the kit (the tolerances' basis)."""
    import json

    from ..export.conformance import runtime_noise

    try:
        figures = runtime_noise(args.kit)
    except (rc.ConformanceInputError, OSError, ValueError, KeyError) as exc:
        print(f"tinyio-export conformance noise: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return rc.EXIT_UNUSABLE
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    for precision, item in figures.items():
        print(f"{precision}: {item['windows']} windows, per-window |dv| against the kit's reference run (m/s):")
        for name, f in item["configurations"].items():
            print(f"  {name}: median {f['p50_abs']:.3g}, p90 {f['p90_abs']:.3g}, max {f['max_abs']:.3g}")
        bound = item["bound"]
        print(f"  the kit's bound: {', '.join(f'{k} {v:.3g}' for k, v in bound.items())}")
    return 0


NAME = "conformance"
HELP = "check an app's port of the streaming pipeline against an export's conformance kit"
DESCRIPTION = (
    "Compare what a port produced on a phone (per-window outputs for the golden windows and/or "
    "the trajectory of the kit's stream) with the kit. Exit 0 conforms, 1 differs (the first "
    "differing sample named, every difference summarised), 2 unusable input. `noise DIR`: the runtime noise the "
    "kit's tolerances are set from."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `conformance`."""
    sub = p.add_subparsers(dest="conformance_command", metavar="ACTION", required=True)
    check = sub.add_parser(
        "check",
        help="compare a port's outputs with the kit",
        description='OUTPUTS: JSON {"windows": {precision: [[vx, vy], ...]}, "trajectory": '
        '{precision: [[t, x, y(, vx, vy)], ...]}, "long": {precision: [[t, x, y, vx, vy], ...]}, "inputs": '
        '{"stream"|"long": {row: [6][window]}}, "counters": {"samples"|"events"|"long": {name: count}}} (any '
        "subset) or CSV (precision,window,vx,vy | t,x,y[,vx,vy] | precision,t,x,y[,vx,vy]); every failing check "
        "is listed, margins are printed on a pass; docs/streaming-contract.md.",
    )
    rc.add_check_arguments(check)
    check.set_defaults(func=run)
    noise = sub.add_parser(
        "noise",
        help="how far ONNX Runtime configurations running the kit's own files are from it (the tolerances' basis)",
        description="Run each precision's file of the export folder with each window alone, with 2 threads and "
        "with graph optimisation off, on the kit's windows, and print the largest |dv| against the kit's reference "
        "run (the fp16 and int8 bounds are 4 x this, measured when the kit is built; docs/streaming-contract.md, "
        "Tolerances).",
    )
    noise.add_argument("kit", metavar="DIR", help="the export folder (or its conformance/ kit)")
    noise.add_argument("--json", action="store_true", help="print one JSON object")
    noise.set_defaults(func=run_noise)
