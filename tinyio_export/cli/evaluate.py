"""`tinyio-export evaluate`: ATE / RTE / PDE on sequences, waypoint metrics on phone logs."""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

from tinyio_runtime.orientation import ORIENTATION_MODES
from tinyio_runtime.pdr import STEP_LENGTH_MODELS

from ..console import Progress, info, table
from ..data.bundled import bundled_sequences_dir
from ..evaluate import EvaluateInputError, evaluate_sequences, load_evaluation_sequences, predictor_for, zero_velocity
from ..evaluate_recordings import evaluate_recordings, find_recordings, format_recordings_report
from ..onnx_file import SAMPLE_RATE_HZ
from ..util.errors import EXIT_CHECK_FAILED, EXIT_OK, UsageError
from .args import add_window_argument, dump_json, int_at_least

NAME = "evaluate"
HELP = "ATE, RTE, PDE of a checkpoint or exported model on sequences; aligned errors on recordings"
DESCRIPTION = (
    "Per-sequence and mean ATE, RTE and PDE (RoNIN's definitions and "
    "trajectory reconstruction) of a .pt checkpoint or an .onnx/.ort file; on "
    "recordings (Android sensor logs, CSV, Sensor Logger, phyphox), the aligned metrics per walk and their "
    "medians; with --baseline pdr, the model beside the step counter and standing still, whole walk and 30 s "
    "pieces, with the medians per folder (exit 1 if a walk was unreadable and skipped)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of `evaluate`."""
    p.add_argument("model", nargs="?", help="checkpoint or .onnx/.ort (default: the bundled checkpoint)")
    p.add_argument(
        "--data",
        help="folder of RoNIN-layout sequences (default: the bundled held-out sequences), or "
        "Android sensor logs (a .txt/.txt.gz file or a folder searched recursively: "
        "waypoint metrics per walk and their medians), or one recording file",
    )
    p.add_argument("--baseline", choices=["zero-velocity", "pdr"],
                   help="zero-velocity: evaluate standing still instead of a model; pdr: the model (default: the "
                        "bundled checkpoint) beside the step counter and standing still, on recordings and RoNIN "
                        "folders (streamed through the runtime's input path)")
    p.add_argument("--group-by", metavar="REGEX",
                   help="with --baseline pdr: group the medians by this pattern's first group in each file name "
                        "(e.g. '_NoDist_([A-Za-z]+)' for a carry) instead of by folder (a name it misses: its folder)")
    p.add_argument("--orientation", choices=ORIENTATION_MODES, default="auto",
                   help="recordings' orientation: the phone's (phone), the 6-axis filter's (6axis), or the phone's "
                        "when it has one (auto, the default)")
    p.add_argument("--step-length", choices=STEP_LENGTH_MODELS, default="fixed",
                   help="the step counter's step length: fixed 0.7 m (default) or linear in the cadence")
    p.add_argument("--step", type=int_at_least(1), default=10, help="window step in frames (default 10)")
    p.add_argument("--threads", type=int_at_least(1, 1024), default=1)
    p.add_argument("--json", action="store_true")
    add_window_argument(p)


def run(args: argparse.Namespace) -> int:
    """ATE / RTE / PDE on RoNIN-layout sequences, or the waypoint metrics on Android logs."""

    if args.group_by:
        try:
            re.compile(args.group_by)
        except re.error as exc:
            raise UsageError(f"--group-by {args.group_by!r}: not a regular expression ({exc})") from None
    if args.data and (Path(args.data).is_file() or args.baseline == "pdr" or _has_recordings(args.data)):
        return run_on_recordings(args)  # recordings (or every RoNIN folder, streamed, beside the step counter)

    data = args.data or bundled_sequences_dir("heldout")
    try:
        if args.baseline:
            if args.model:
                raise UsageError("give a model or --baseline, not both")

            predict, source, window, rate = zero_velocity, "zero-velocity baseline", 200, 200.0
        else:
            predict, source, window, rate = predictor_for(
                args.model, threads=args.threads, step=args.step, window=args.window
            )
        sequences, skipped = load_evaluation_sequences(data, window, args.step, rate)
        if not sequences:
            reasons = "; ".join(f"{s['sequence']}: {s['reason']}" for s in skipped)
            raise UsageError(f"{data}: no sequence can be evaluated ({reasons})")
        result = {
            "model": source,
            "data": str(data),
            "window": window,
            "sample_rate_hz": rate,
            **evaluate_sequences(predict, sequences, window, step=args.step, rate_hz=rate),
            "skipped": skipped,
        }
    except EvaluateInputError as exc:
        raise UsageError(str(exc)) from None
    for seq in sequences:
        if seq.resampled_from_hz is not None:
            info(f"{seq.name}: recorded at {seq.resampled_from_hz:.4g} Hz, resampled to the model's {rate:g} Hz")
    if args.json:
        dump_json(result)
    else:
        rows = [
            [r["sequence"], r["frames"], f"{r['ate']:.3f}", f"{r['rte']:.3f}", f"{r['pde']:.4f}"]
            for r in result["sequences"]
        ]
        m = result["mean"]
        rows.append(["mean", "", f"{m['ate']:.3f}", f"{m['rte']:.3f}", f"{m['pde']:.4f}"])
        print(f"{source} on {data} (RoNIN trajectory reconstruction, metres; frames at {rate:g} Hz)\n")
        print(table(["sequence", "frames", "ATE", "RTE", "PDE"], rows))
        for s in skipped:
            print(f"skipped {s['sequence']}: {s['reason']}")
    return EXIT_CHECK_FAILED if skipped else EXIT_OK


def _has_recordings(data: str) -> bool:
    """Does ``data`` hold recordings other than RoNIN sequence folders (those keep RoNIN's reconstruction)?"""
    return any(not (p.is_dir() and (p / "data.hdf5").is_file()) for p in find_recordings(data))


def run_on_recordings(args: Any) -> int:
    """`tinyio-export evaluate MODEL --data RECORDINGS`: the recordings form of the command (exit 1 if a walk was
    skipped, 2 if none could be read)."""

    paths = find_recordings(args.data) or [Path(args.data)]
    baseline = getattr(args, "baseline", None)
    if baseline == "zero-velocity":
        if args.model:
            raise UsageError("give a model or --baseline zero-velocity, not both")

        window = 200  # the paper's and the bundled model's window: only when the windows start matters here
        predict, source, rate = zero_velocity, "zero-velocity baseline", float(SAMPLE_RATE_HZ)
    else:
        try:
            predict, source, window, rate = predictor_for(
                args.model, threads=args.threads, step=args.step, window=getattr(args, "window", None)
            )
        except EvaluateInputError as exc:
            raise UsageError(str(exc)) from None
    if args.step < 1:
        raise UsageError("--step must be >= 1")
    bar = Progress(len(paths), "evaluate")
    result = evaluate_recordings(predict, paths, window, args.step, rate, progress=lambda name: bar.update(1, name),
                                 baseline=baseline, orientation=getattr(args, "orientation", "auto"),
                                 root=Path(args.data) if Path(args.data).is_dir() else None,
                                 group_by=getattr(args, "group_by", None),
                                 step_length_model=getattr(args, "step_length", "fixed"))
    bar.close()
    if not result["walks"]:  # nothing could be read: unusable input, not a failed check
        first = result["skipped"][0]["reason"]
        more = f" (and {len(paths) - 1} more recordings unreadable)" if len(paths) > 1 else ""
        raise UsageError(first + more)
    result = {"model": source, "data": str(args.data), **result}
    if args.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(
            f"{source} on {args.data}: {len(paths)} recordings, windows of {window} every {args.step} at "
            f"{rate:g} Hz (the runtime's model_features path), {result['elapsed_s']:.0f} s\n"
        )
        print(format_recordings_report(result))
    if result["skipped"]:
        print(
            f"tinyio-export: {len(result['skipped'])} of {len(paths)} recordings skipped (unreadable)", file=sys.stderr
        )
        return EXIT_CHECK_FAILED
    return EXIT_OK
