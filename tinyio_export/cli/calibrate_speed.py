"""`tinyio-export calibrate-speed`: one output gain fitted on waypoint distances, folded into the last layer."""

from __future__ import annotations

import argparse
import sys

from ..checkpoint import load_checkpoint, save_checkpoint
from ..evaluate import torch_predictor
from ..profile import count_params
from ..speed_gain import SpeedGainError, apply_speed_gain, fit_speed_gain
from ..util.errors import EXIT_OK, UsageError
from ..writes import guarded_output, refuse_overlaps
from .args import add_file_output_arguments, dump_json, int_at_least, new_output_file
from .train import load_sources

NAME = "calibrate-speed"
HELP = "fit one output gain so dead-reckoned distances match waypoints"
DESCRIPTION = (
    "Fit the least-squares gain of the distances the streamed estimate covers between "
    "consecutive waypoints onto the true ones, on training walks, and fold it into the "
    "last layer (docs/training.md)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `calibrate-speed`."""
    p.add_argument("checkpoint", help="checkpoint to calibrate (train or deploy form)")
    p.add_argument(
        "--data",
        required=True,
        action="append",
        help="Android sensor logs with waypoints (folders searched recursively); repeatable. Use "
        "training walks, never the held-out ones",
    )
    p.add_argument("--out", required=True, help="calibrated checkpoint to write")
    p.add_argument("--step", type=int_at_least(1), default=10, help="window step in frames (default 10)")
    p.add_argument("--threads", type=int_at_least(1, 1024), default=1, help="torch threads")
    add_file_output_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Fit the speed gain on the walks of --data and write the calibrated checkpoint."""
    refuse_overlaps({"--out": args.out}, {"the checkpoint": args.checkpoint,
                                          **{f"the data {d}": d for d in args.data}})
    out = new_output_file(args.out, "--out", args.force)
    ckpt = load_checkpoint(args.checkpoint, window=args.window)
    sources = load_sources(args.data)
    for path, reason in sources.skipped:
        print(f"tinyio-export calibrate-speed: skipped {path}: {reason}", file=sys.stderr)
    if not sources.walks:
        raise UsageError("calibrate-speed needs waypoint-annotated walks (Android logs with TYPE_WAYPOINT) in --data")
    import torch

    torch.set_num_threads(args.threads)
    try:
        fit = fit_speed_gain(torch_predictor(ckpt.model), sources.walks, ckpt.config.window, args.step)
    except SpeedGainError as exc:
        raise UsageError(str(exc)) from None
    model = apply_speed_gain(ckpt.model, fit["gain"])
    fit = {**fit, "data": list(args.data), "source_sha256": ckpt.sha256}
    with guarded_output(out, directory=False, needed_bytes=8 * count_params(model) + 2**20):
        save_checkpoint(out, model, provenance={**ckpt.provenance, "speed_gain": fit})
    if args.json:
        dump_json({"out": str(out), **fit})
    else:
        print(
            f"wrote {out}: speed gain {fit['gain']:.4f} (estimated / true waypoint distance was "
            f"{fit['ratio_before']:.3f} over {fit['metres']:.0f} m in {fit['walks']} walks)"
        )
    return EXIT_OK
