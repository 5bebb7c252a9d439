"""`tinyio-export train`: train or fine-tune on RoNIN-layout sequences and phone logs."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from tinyio_runtime.ronin import SequenceFormatError

from ..checkpoint import load_checkpoint
from ..data.training_set import DataSourceError, find_sources, windows_of
from ..train import TrainSettings, train
from ..util.errors import EXIT_OK, UsageError
from ..writes import refuse_overlaps
from .args import dump_json, finite_float, int_at_least, output_file

NAME = "train"
HELP = "train or fine-tune TinyIO / R-ResNet on RoNIN-layout data and phone logs"
DESCRIPTION = (
    "Adam, MSE, ReduceLROnPlateau; stops when the learning rate falls below 1e-6 "
    "or at --epochs. Resumable (--resume) and deterministic for a seed on CPU."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `train`."""
    p.add_argument(
        "--data",
        required=True,
        action="append",
        help="folder of RoNIN-layout sequences and/or Android sensor logs with waypoints (searched "
        "recursively); repeat to mix several",
    )
    p.add_argument(
        "--val-data",
        action="append",
        help="validation data, same kinds, repeatable (default: the last tenth of --data)",
    )
    p.add_argument("--init", help="fine-tune: start from this training-form checkpoint (its layout and arch)")
    p.add_argument("--out", required=True, help="checkpoint to write")
    p.add_argument("--arch", choices=["tinyio", "r-resnet"], default="tinyio")
    p.add_argument("--epochs", type=int_at_least(1), default=40)
    p.add_argument("--batch-size", type=int_at_least(1), default=128)
    p.add_argument("--lr", type=finite_float(0.0, 10.0), default=1e-4)
    p.add_argument("--patience", type=int_at_least(0), default=3, help="ReduceLROnPlateau patience (epochs)")
    p.add_argument("--step", type=int_at_least(1), default=10, help="window step in frames")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument(
        "--threads", type=int_at_least(1, 1024), default=1, help="torch threads (1 is fastest on a shared 2-core CPU)"
    )
    p.add_argument(
        "--augment",
        choices=["none", "robust"],
        default="none",
        help="training augmentations: none (RoNIN's random horizontal rotation only) or robust (also random "
        "scaling of the dynamic acceleration, time warp, tilt, sensor biases and noise: for other phones, people "
        "and carries; docs/training.md)",
    )
    p.add_argument("--max-batches", type=int_at_least(1), help="cap batches per epoch (quick runs)")
    p.add_argument("--resume", action="store_true", help="continue from <out>.resume")
    p.add_argument("--force", action="store_true", help="overwrite --out")
    p.add_argument("--json", action="store_true")


def load_sources(paths: list[str]) -> Any:
    """Every sequence and walk below `paths` (`data.training_set.find_sources`); an unusable folder is a UsageError."""

    try:
        return find_sources(paths)
    except (SequenceFormatError, DataSourceError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None


def run(args: argparse.Namespace) -> int:
    """Train (or fine-tune) on --data, validated on --val-data, and write the best checkpoint."""
    refuse_overlaps({"--out": args.out}, {"--init": args.init, **{f"the data {d}": d for d in
                                                                   [*args.data, *(args.val_data or [])]}})
    out = output_file(args.out, "--out", parent_made=True)
    sources = load_sources(args.data)
    if args.val_data:
        train_sources, val_sources = sources, load_sources(args.val_data)
    else:  # hold out the last tenth of the sequences and of the walks (at least one each) for validation
        if len(sources.sequences) == 1 or len(sources.walks) == 1 or len(sources) < 2:
            raise UsageError("need --val-data, or at least two sequences / walks in --data to hold one out")
        train_sources, val_sources = sources.split_last(0.1)
    for path, reason in sources.skipped:
        print(f"tinyio-export train: skipped {path}: {reason}", file=sys.stderr)
    try:
        train_set, val_set = windows_of(train_sources, 200, args.step), windows_of(val_sources, 200, args.step)
    except DataSourceError as exc:
        raise UsageError(str(exc)) from None
    init_state, config = None, None
    if args.init:
        start = load_checkpoint(args.init)
        if start.form != "train":
            raise UsageError(
                f"{args.init}: a {start.form}-form checkpoint cannot be fine-tuned (RepBlocks fused); "
                "give the training-form checkpoint"
            )
        init_state, config, args.arch = start.model.state_dict(), start.config, start.config.arch
    settings = TrainSettings(
        arch=args.arch,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        threads=args.threads,
        plateau_patience=args.patience,
        max_batches_per_epoch=args.max_batches,
        augment=args.augment,
    )
    if out.exists() and not (args.force or args.resume):
        raise UsageError(f"{out} exists; pass --force to overwrite it (or --resume to continue its run)")
    try:
        provenance = {
            "data": list(args.data),
            "val_data": args.val_data,
            "windows": len(train_set),
            "real_walks": len(train_sources.walks),
            "sequences": len(train_sources.sequences),
            "init": args.init,
            "step": args.step,
            "command": "tinyio-export " + " ".join(sys.argv[1:]),
        }
        result = train(
            train_set,
            val_set,
            out,
            settings,
            resume=args.resume,
            provenance=provenance,
            config=config,
            init_state=init_state,
            force=args.force,
        )
    except ValueError as exc:  # empty data, no or an unusable resume state, a resume file of other settings
        raise UsageError(str(exc)) from None
    if args.json:
        dump_json(result)
    else:
        print(
            f"wrote {result['out']} (best validation MSE {result['best_val_loss']:.4f} after "
            f"{len(result['history'])} epochs)"
        )
    return EXIT_OK
