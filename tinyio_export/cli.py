"""`tinyio-export` command line: thin wrappers that parse arguments and call the library.

Exit codes: 0 success, 1 a check failed (budget, parity), 2 unusable input (missing or unreadable files).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Sequence

from ._version import __version__
from .budget import BudgetError
from .limits import MAX_WINDOW
from .checkpoint import CheckpointError
from .export import ExportInputError
from .export.command import register as register_export
from .verify import VerifyInputError, register as register_verify
from .writes import OutputError, describe_write_error, is_write_error

EXIT_OK, EXIT_CHECK_FAILED, EXIT_UNUSABLE = 0, 1, 2


class UsageError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


# Errors that mean "this input cannot be used": one line, exit 2, never a traceback. OSError covers an
# unwritable or read-only --out, a directory given for a file (--junit DIR, --out DIR), a full disk.
_UNUSABLE: tuple[type[BaseException], ...] = (
    CheckpointError, BudgetError, ExportInputError, VerifyInputError, UsageError, OutputError, FileNotFoundError,
    FileExistsError, OSError)


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (`prog: error: ...`, exit 2), like every other refusal."""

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
                f"must be >= {low}" + (f" and <= {high}" if high is not None else "") + f", got {value}")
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


def output_folder(path: str | Path, flag: str) -> Path:
    """`path` as a folder to write into, checked before any work is done: not a file, and writable."""
    out = Path(path)
    existing = _nearest_existing(out.absolute())
    if not existing.is_dir():
        raise UsageError(f"{flag} {out}: {existing} is a file, not a folder")
    _writable(existing, flag, out)
    return out


def _add_window_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--window", type=int_at_least(2, MAX_WINDOW), metavar="N",
                   help="window length of a checkpoint without our config (default: RoNIN's config.json beside "
                        "it or above checkpoints/, else inferred from the head; ambiguous is refused)")


def _dump_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=False, default=str))


# ----------------------------------------------------------------------------------------- profile
def _cmd_profile(args: argparse.Namespace) -> int:
    from .profiling_report import format_profile_report, profile_report

    if args.checkpoint and Path(args.checkpoint).suffix.lower() in (".onnx", ".ort"):
        from .onnx_profile import OnnxProfileError, format_onnx_profile_report, onnx_profile_report

        try:
            report = onnx_profile_report(args.checkpoint, budget_path=args.budget)
        except OnnxProfileError as exc:
            raise UsageError(str(exc)) from None
        if args.json:
            _dump_json(report)
        else:
            print(format_onnx_profile_report(report))
        return EXIT_OK if report["within_budget"] else EXIT_CHECK_FAILED
    report = profile_report(args.checkpoint, arch=args.arch, budget_path=args.budget, window=args.window)
    if args.json:
        _dump_json(report)
    else:
        print(format_profile_report(report))
    return EXIT_OK if report["within_budget"] else EXIT_CHECK_FAILED


# -------------------------------------------------------------------------------------------- fuse
def _cmd_fuse(args: argparse.Namespace) -> int:
    from .checkpoint import load_checkpoint, save_checkpoint
    from .profile import count_params
    from .reparam import reparameterize

    out = output_file(args.out, "--out", parent_made=True)
    ckpt = load_checkpoint(args.checkpoint, window=args.window)
    if out.exists() and not args.force:
        raise UsageError(f"{out} exists; pass --force to overwrite it")
    from .writes import guarded_output

    deploy = ckpt.model if ckpt.form == "deploy" else reparameterize(ckpt.model)
    with guarded_output(out, directory=False, needed_bytes=8 * count_params(deploy) + 2 ** 20):
        save_checkpoint(out, deploy, provenance={"source": str(ckpt.path), "source_sha256": ckpt.sha256,
                                                 "made_by": "fuse"})
    result = {"source": str(ckpt.path), "out": str(out), "form": "deploy",
              "params_train": count_params(ckpt.model), "params_deploy": count_params(deploy)}
    if args.json:
        _dump_json(result)
    else:
        print(f"wrote {out}: deploy form, {result['params_deploy']:,} params (from {result['params_train']:,})")
    return EXIT_OK


# ---------------------------------------------------------------------------------- calibrate-speed
def _cmd_calibrate_speed(args: argparse.Namespace) -> int:
    from .checkpoint import load_checkpoint, save_checkpoint
    from .evaluate import torch_predictor
    from .profile import count_params
    from .speed_gain import SpeedGainError, apply_speed_gain, fit_speed_gain
    from .writes import guarded_output

    out = output_file(args.out, "--out", parent_made=True)
    if out.exists() and not args.force:
        raise UsageError(f"{out} exists; pass --force to overwrite it")
    ckpt = load_checkpoint(args.checkpoint, window=args.window)
    sources = _load_sources(args.data)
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
    with guarded_output(out, directory=False, needed_bytes=8 * count_params(model) + 2 ** 20):
        save_checkpoint(out, model, provenance={**ckpt.provenance, "speed_gain": fit})
    if args.json:
        _dump_json({"out": str(out), **fit})
    else:
        print(f"wrote {out}: speed gain {fit['gain']:.4f} (estimated / true waypoint distance was "
              f"{fit['ratio_before']:.3f} over {fit['metres']:.0f} m in {fit['walks']} walks)")
    return EXIT_OK


# ---------------------------------------------------------------------------------------- simulate
def _cmd_simulate(args: argparse.Namespace) -> int:
    from .console import Progress
    from .data.simulate import check_simulation_size, simulate_dataset

    try:
        check_simulation_size(args.minutes, args.sequences)
    except ValueError as exc:
        raise UsageError(f"--{str(exc)}") from None
    out = output_folder(args.out, "--out")
    if out.exists() and any(out.iterdir()) and not args.force:
        raise UsageError(f"{out} is not empty; pass --force to add to or replace its sequences")
    bar = Progress(args.sequences, "simulating")
    paths = simulate_dataset(out, sequences=args.sequences, minutes=args.minutes, seed=args.seed,
                             progress=lambda i, n: bar.update(1))
    bar.close()
    hours = args.sequences * args.minutes / 60
    if args.json:
        _dump_json({"out": str(out), "sequences": [str(p) for p in paths], "hours": hours, "seed": args.seed})
    else:
        print(f"wrote {len(paths)} sequences ({hours:.2f} h at 200 Hz, seed {args.seed}) to {out}")
    return EXIT_OK


# ------------------------------------------------------------------------------------------- train
def _load_sources(paths: list[str]):
    from tinyio_runtime.ronin import SequenceFormatError

    from .data.training_set import DataSourceError, find_sources

    try:
        return find_sources(paths)
    except (SequenceFormatError, DataSourceError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None


def _cmd_train(args: argparse.Namespace) -> int:
    from .checkpoint import load_checkpoint
    from .data.training_set import DataSourceError, windows_of
    from .train import TrainSettings, train

    out = output_file(args.out, "--out", parent_made=True)
    sources = _load_sources(args.data)
    if args.val_data:
        train_sources, val_sources = sources, _load_sources(args.val_data)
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
            raise UsageError(f"{args.init}: a {start.form}-form checkpoint cannot be fine-tuned (RepBlocks fused); "
                             "give the training-form checkpoint")
        init_state, config, args.arch = start.model.state_dict(), start.config, start.config.arch
    settings = TrainSettings(arch=args.arch, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                             seed=args.seed, threads=args.threads, plateau_patience=args.patience,
                             max_batches_per_epoch=args.max_batches)
    if out.exists() and not (args.force or args.resume):
        raise UsageError(f"{out} exists; pass --force to overwrite it (or --resume to continue its run)")
    try:
        provenance = {"data": list(args.data), "val_data": args.val_data, "windows": len(train_set),
                      "real_walks": len(train_sources.walks), "sequences": len(train_sources.sequences),
                      "init": args.init, "step": args.step, "command": "tinyio-export " + " ".join(sys.argv[1:])}
        result = train(train_set, val_set, out, settings, resume=args.resume, provenance=provenance,
                       config=config, init_state=init_state, force=args.force)
    except ValueError as exc:  # empty data, no or an unusable resume state, a resume file of other settings
        raise UsageError(str(exc)) from None
    if args.json:
        _dump_json(result)
    else:
        print(f"wrote {result['out']} (best validation MSE {result['best_val_loss']:.4f} after "
              f"{len(result['history'])} epochs)")
    return EXIT_OK


# ---------------------------------------------------------------------------------------- evaluate
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from tinyio_runtime.android import find_android_logs

    from .evaluate_recordings import run_evaluate_command

    if args.data and (Path(args.data).is_file() or find_android_logs(args.data)):
        return run_evaluate_command(args)  # Android logs (waypoints) or a single recording file

    from .console import info, table
    from .data.bundled import bundled_sequences_dir
    from .evaluate import EvaluateInputError, evaluate_sequences, load_evaluation_sequences, predictor_for

    data = args.data or bundled_sequences_dir("heldout")
    try:
        if args.baseline:
            if args.model:
                raise UsageError("give a model or --baseline, not both")
            from .evaluate import zero_velocity

            predict, source, window, rate = zero_velocity, "zero-velocity baseline", 200, 200.0
        else:
            predict, source, window, rate = predictor_for(args.model, threads=args.threads, step=args.step,
                                                            window=args.window)
        sequences, skipped = load_evaluation_sequences(data, window, args.step, rate)
        if not sequences:
            reasons = "; ".join(f"{s['sequence']}: {s['reason']}" for s in skipped)
            raise UsageError(f"{data}: no sequence can be evaluated ({reasons})")
        result = {"model": source, "data": str(data), "window": window, "sample_rate_hz": rate,
                  **evaluate_sequences(predict, sequences, window, step=args.step, rate_hz=rate), "skipped": skipped}
    except EvaluateInputError as exc:
        raise UsageError(str(exc)) from None
    for seq in sequences:
        if seq.resampled_from_hz is not None:
            info(f"{seq.name}: recorded at {seq.resampled_from_hz:.4g} Hz, resampled to the model's {rate:g} Hz")
    if args.json:
        _dump_json(result)
    else:
        rows = [[r["sequence"], r["frames"], f"{r['ate']:.3f}", f"{r['rte']:.3f}", f"{r['pde']:.4f}"]
                for r in result["sequences"]]
        m = result["mean"]
        rows.append(["mean", "", f"{m['ate']:.3f}", f"{m['rte']:.3f}", f"{m['pde']:.4f}"])
        print(f"{source} on {data} (RoNIN trajectory reconstruction, metres; frames at {rate:g} Hz)\n")
        print(table(["sequence", "frames", "ATE", "RTE", "PDE"], rows))
        for s in skipped:
            print(f"skipped {s['sequence']}: {s['reason']}")
    return EXIT_CHECK_FAILED if skipped else EXIT_OK


# ------------------------------------------------------------------------------------------ deploy
def _cmd_deploy(args: argparse.Namespace) -> int:
    from .pipeline import deploy
    from .report import format_terminal

    formats = [f for part in args.formats for f in part.split(",") if f] if args.formats else None
    result = deploy(args.checkpoint, args.out, data=args.data, calib=args.calib, formats=formats, force=args.force,
                    replay_seconds=args.replay_seconds, check_seconds=args.check_seconds, window=args.window)
    if args.json:
        _dump_json({k: v for k, v in result.items()})
    else:
        print()
        print(format_terminal(result))
        print()
        for line in result["failures"]:
            print(f"FAILED  {line}")
        verdict = "PASSED" if result["passed"] else "FAILED"
        print(f"{verdict} in {result['total_seconds']:.0f} s. Report: {result['files']['html']} "
              f"(and report.md); artifacts and manifest.json in {args.out}/")
    return EXIT_OK if result["passed"] else EXIT_CHECK_FAILED


# --------------------------------------------------------------------------------------- the parser
def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="tinyio-export",
        description="Export a trained TinyIO inertial-odometry network to phones, verify it, profile it.",
        epilog="Exit codes: 0 ok, 1 a check failed, 2 unusable input.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("profile", help="params, FLOPs and peak memory beside the paper's budget",
                       description="Params, FLOPs (thop-style) and peak memory of the training and deploy "
                                   "forms, beside the paper's Table I. Exits 1 when the deploy model is over budget.")
    p.add_argument("checkpoint", nargs="?", help="checkpoint (.pt/.pth); default: the bundled demo checkpoint")
    p.add_argument("--arch", choices=["tinyio", "r-resnet"], help="profile the paper's layout (random weights) instead of a checkpoint")
    p.add_argument("--budget", help="budget TOML (default: models/<arch>/budget.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_window_argument(p)
    p.set_defaults(func=_cmd_profile)

    p = sub.add_parser("fuse", help="write the deploy (fused, BatchNorm-free) checkpoint",
                       description="Fuse every RepBlock and fold every BatchNorm; write a deploy checkpoint.")
    p.add_argument("checkpoint", nargs="?", help="checkpoint; default: the bundled demo checkpoint")
    p.add_argument("--out", required=True, help="output checkpoint path (e.g. deploy.pt)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--json", action="store_true")
    _add_window_argument(p)
    p.set_defaults(func=_cmd_fuse)

    p = sub.add_parser("calibrate-speed", help="fit one output gain so dead-reckoned distances match waypoints",
                       description="Fit the least-squares gain of the distances the streamed estimate covers between "
                                   "consecutive waypoints onto the true ones, on training walks, and fold it into the "
                                   "last layer (docs/training.md).")
    p.add_argument("checkpoint", help="checkpoint to calibrate (train or deploy form)")
    p.add_argument("--data", required=True, action="append",
                   help="Android sensor logs with waypoints (folders searched recursively); repeatable. Use "
                        "training walks, never the held-out ones")
    p.add_argument("--out", required=True, help="calibrated checkpoint to write")
    p.add_argument("--step", type=int_at_least(1), default=10, help="window step in frames (default 10)")
    p.add_argument("--threads", type=int_at_least(1, 1024), default=1, help="torch threads")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--json", action="store_true")
    _add_window_argument(p)
    p.set_defaults(func=_cmd_calibrate_speed)

    p = sub.add_parser("simulate", help="write synthetic phone IMU sequences in RoNIN's layout",
                       description="Simulate pedestrians carrying a phone (hand, pocket, bag) and write "
                                   "RoNIN-layout sequence folders (data.hdf5 + info.json).")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--sequences", type=int_at_least(1), default=10, help="number of sequences (default 10)")
    p.add_argument("--minutes", type=finite_float(0.0), default=5.0,
                   help="minutes per sequence, at most 60 (each is simulated in memory, ~15 MB a minute)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="non-negative seed (default 0)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("train", help="train or fine-tune TinyIO / R-ResNet on RoNIN-layout data and phone logs",
                       description="Adam, MSE, ReduceLROnPlateau; stops when the learning rate falls below 1e-6 "
                                   "or at --epochs. Resumable (--resume) and deterministic for a seed on CPU.")
    p.add_argument("--data", required=True, action="append",
                   help="folder of RoNIN-layout sequences and/or Android sensor logs with waypoints (searched "
                        "recursively); repeat to mix several")
    p.add_argument("--val-data", action="append",
                   help="validation data, same kinds, repeatable (default: the last tenth of --data)")
    p.add_argument("--init", help="fine-tune: start from this training-form checkpoint (its layout and arch)")
    p.add_argument("--out", required=True, help="checkpoint to write")
    p.add_argument("--arch", choices=["tinyio", "r-resnet"], default="tinyio")
    p.add_argument("--epochs", type=int_at_least(1), default=40)
    p.add_argument("--batch-size", type=int_at_least(1), default=128)
    p.add_argument("--lr", type=finite_float(0.0, 10.0), default=1e-4)
    p.add_argument("--patience", type=int_at_least(0), default=3, help="ReduceLROnPlateau patience (epochs)")
    p.add_argument("--step", type=int_at_least(1), default=10, help="window step in frames")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--threads", type=int_at_least(1, 1024), default=1,
                   help="torch threads (1 is fastest on a shared 2-core CPU)")
    p.add_argument("--max-batches", type=int_at_least(1), help="cap batches per epoch (quick runs)")
    p.add_argument("--resume", action="store_true", help="continue from <out>.resume")
    p.add_argument("--force", action="store_true", help="overwrite --out")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("evaluate", help="ATE, RTE, PDE of a checkpoint or exported model on sequences",
                       description="Per-sequence and mean ATE, RTE and PDE (RoNIN's definitions and "
                                   "trajectory reconstruction) of a .pt checkpoint or an .onnx/.ort file; on "
                                   "Android sensor logs, the waypoint metrics per walk and their medians "
                                   "(exit 1 if a walk was unreadable and skipped).")
    p.add_argument("model", nargs="?", help="checkpoint or .onnx/.ort (default: the bundled checkpoint)")
    p.add_argument("--data", help="folder of RoNIN-layout sequences (default: the bundled held-out sequences), or "
                                  "Android sensor logs (a .txt/.txt.gz file or a folder searched recursively: "
                                  "waypoint metrics per walk and their medians), or one recording file")
    p.add_argument("--baseline", choices=["zero-velocity"], help="evaluate a baseline instead of a model")
    p.add_argument("--step", type=int_at_least(1), default=10, help="window step in frames (default 10)")
    p.add_argument("--threads", type=int_at_least(1, 1024), default=1)
    p.add_argument("--json", action="store_true")
    _add_window_argument(p)
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("deploy", help="the whole job: checkpoint -> verified phone artifacts + report",
                       description="Load, fuse and fold, export every format (int8 calibrated), verify every "
                                   "artifact, profile against the budget, replay held-out sequences through "
                                   "tinyio_runtime, and write report.html / report.md. Exit codes as verify.")
    p.add_argument("checkpoint", nargs="?", help="checkpoint; default: the bundled demo checkpoint")
    p.add_argument("--out", default="artifacts", help="output folder (default: artifacts)")
    p.add_argument("--data", help="held-out RoNIN-layout sequences (default: the bundled synthetic held-out split)")
    p.add_argument("--calib", help="int8 calibration sequences (default: the bundled calibration split)")
    p.add_argument("--formats", nargs="+", help="formats to export (default: all installed)")
    p.add_argument("--replay-seconds", type=finite_float(0.0, inclusive_low=True), default=20.0,
                   help="seconds of each held-out sequence to stream")
    p.add_argument("--check-seconds", type=finite_float(0.0, inclusive_low=True), default=60.0,
                   help="seconds of each held-out sequence for the int8 criterion, verify and the plots")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.add_argument("--json", action="store_true")
    _add_window_argument(p)
    p.set_defaults(func=_cmd_deploy)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


# Commands that live beside their module (`register(subparsers)`), in help order.
_EXTRA_COMMANDS: list[Callable[[Any], None]] = [register_export, register_verify]


def _one_line(exc: BaseException) -> str:
    """An error as one line: an OSError as `strerror: filename`, anything else its first line."""
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.strerror or exc}: {exc.filename}"
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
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
