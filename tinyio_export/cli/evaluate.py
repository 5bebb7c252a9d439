"""`tinyio-export evaluate`: ATE / RTE / PDE on sequences, waypoint metrics on phone logs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tinyio_runtime import android
from tinyio_runtime.android import find_android_logs

from ..console import Progress, info, table
from ..data.bundled import bundled_sequences_dir
from ..evaluate import EvaluateInputError, evaluate_sequences, load_evaluation_sequences, predictor_for, zero_velocity
from ..evaluate_recordings import evaluate_recordings, format_recordings_report
from ..onnx_file import SAMPLE_RATE_HZ
from ..util.errors import EXIT_CHECK_FAILED, EXIT_OK, UsageError
from .args import add_window_argument, dump_json, int_at_least

NAME = "evaluate"
HELP = "ATE, RTE, PDE of a checkpoint or exported model on sequences"
DESCRIPTION = (
    "Per-sequence and mean ATE, RTE and PDE (RoNIN's definitions and "
    "trajectory reconstruction) of a .pt checkpoint or an .onnx/.ort file; on "
    "Android sensor logs, the waypoint metrics per walk and their medians "
    "(exit 1 if a walk was unreadable and skipped)."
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
    p.add_argument("--baseline", choices=["zero-velocity"], help="evaluate a baseline instead of a model")
    p.add_argument("--step", type=int_at_least(1), default=10, help="window step in frames (default 10)")
    p.add_argument("--threads", type=int_at_least(1, 1024), default=1)
    p.add_argument("--json", action="store_true")
    add_window_argument(p)


def run(args: argparse.Namespace) -> int:
    """ATE / RTE / PDE on RoNIN-layout sequences, or the waypoint metrics on Android logs."""

    if args.data and (Path(args.data).is_file() or find_android_logs(args.data)):
        return run_on_recordings(args)  # Android logs (waypoints) or a single recording file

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


def run_on_recordings(args: Any) -> int:
    """`tinyio-export evaluate MODEL --data LOGS`: the recordings form of the command (exit 1 if a walk was
    skipped, 2 if none could be read)."""

    paths = android.find_android_logs(args.data) or [Path(args.data)]
    if args.baseline:
        if args.model:
            raise UsageError("give a model or --baseline, not both")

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
    result = evaluate_recordings(predict, paths, window, args.step, rate, progress=lambda name: bar.update(1, name))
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
