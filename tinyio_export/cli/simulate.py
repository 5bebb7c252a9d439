"""`tinyio-export simulate`: synthetic phone IMU sequences in RoNIN's layout."""

from __future__ import annotations

import argparse
from typing import Callable

from ..console import Progress
from ..data.simulate import ALL_PLACEMENTS, GAITS, PLACEMENTS, check_simulation_size, simulate_dataset
from ..util.errors import EXIT_OK, UsageError
from .args import dump_json, finite_float, int_at_least, output_folder

NAME = "simulate"
HELP = "write synthetic phone IMU sequences in RoNIN's layout"
DESCRIPTION = (
    "Simulate pedestrians carrying a phone (hand, pocket, bag; optionally in a swinging hand, running) and write "
    "RoNIN-layout sequence folders (data.hdf5 + info.json)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `simulate`."""
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--sequences", type=int_at_least(1), default=10, help="number of sequences (default 10)")
    p.add_argument(
        "--minutes",
        type=finite_float(0.0),
        default=5.0,
        help="minutes per sequence, at most 60 (each is simulated in memory, ~15 MB a minute)",
    )
    p.add_argument("--seed", type=int_at_least(0), default=0, help="non-negative seed (default 0)")
    p.add_argument(
        "--placements",
        type=_choices(ALL_PLACEMENTS),
        default=PLACEMENTS,
        help=f"comma-separated phone placements the sequences cycle through, of {','.join(ALL_PLACEMENTS)} "
        f"(default {','.join(PLACEMENTS)})",
    )
    p.add_argument(
        "--gaits",
        type=_choices(tuple(GAITS)),
        default=("walk",),
        help="comma-separated gaits, each taking one full cycle of the placements in turn: walk, run (default walk)",
    )
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument("--json", action="store_true")


def _choices(allowed: tuple) -> Callable[[str], tuple]:
    """An argparse type: a comma-separated, non-empty list of names from ``allowed``."""

    def parse(text: str) -> tuple:
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        bad = [n for n in names if n not in allowed]
        if not names or bad:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of {','.join(allowed)}")
        return names

    return parse


def run(args: argparse.Namespace) -> int:
    """Simulate the sequences and write them in RoNIN's layout."""
    try:
        check_simulation_size(args.minutes, args.sequences)
    except ValueError as exc:
        raise UsageError(f"--{str(exc)}") from None
    out = output_folder(args.out, "--out")
    if out.exists() and any(out.iterdir()) and not args.force:
        raise UsageError(f"{out} is not empty; pass --force to add to or replace its sequences")
    bar = Progress(args.sequences, "simulating")
    paths = simulate_dataset(
        out,
        sequences=args.sequences,
        minutes=args.minutes,
        seed=args.seed,
        progress=lambda i, n: bar.update(1),
        placements=args.placements,
        gaits=args.gaits,
    )
    bar.close()
    hours = args.sequences * args.minutes / 60
    if args.json:
        dump_json({"out": str(out), "sequences": [str(p) for p in paths], "hours": hours, "seed": args.seed})
    else:
        print(f"wrote {len(paths)} sequences ({hours:.2f} h at 200 Hz, seed {args.seed}) to {out}")
    return EXIT_OK
