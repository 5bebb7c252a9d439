"""``tinyio-reckon``: dead-reckon a recording with an exported TinyIO model.

    tinyio-reckon MODEL --input FILE --out traj.csv [--plot traj.png]
                  [--orientation auto|phone|6axis] [--waypoints FILE] [--baseline pdr|none]
                  [--step N] [--threads N] [--json]

Streams the recording through :class:`~tinyio_runtime.reckoner.DeadReckoner`
and writes CSV ``t,x,y`` (first row: the origin, one step before the first
estimate).  The orientation is the phone's own, or the 6-axis filter's when
the recording has none (``--orientation``; :mod:`tinyio_runtime.orientation`).

With ground truth the trajectory starts at the ground truth's position, and
the metrics say whether they were aligned (:func:`~tinyio_runtime.replay.score_recording`):
RoNIN sequences (their init rotor puts the estimate in the ground truth's
frame) get RoNIN's unaligned ATE / RTE / PDE; dense ground truth in another
frame (a CSV's ``gt_x,gt_y``, motion capture) and waypoints (an Android log's
``TYPE_WAYPOINT`` lines, or ``--waypoints FILE`` for any recording) get the
error after the best 2-D rotation + translation. Beside them, the model, the
step counter (:mod:`tinyio_runtime.pdr`, the same orientation) and standing
still, each aligned onto the same ground-truth points, over the whole walk and
in 30 s pieces each aligned on its own. The CSV keeps the estimate's own
frame (no ground truth used beyond the start); the plot shows the model and
the step counter aligned onto the ground truth.

Exit status: 0 ok, 2 unusable input or model (one-line error on stderr).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from typing import List, Optional

import numpy as np

from . import metrics, timebase
from .io import RecordingError, read_recording, write_trajectory_csv
from .model import ModelMetadataError
from .orientation import ORIENTATION_MODES
from .overlap import overlap_problem
from .pdr import STEP_LENGTH_MODELS
from .reckoner import DeadReckoner
from .replay import MODEL_NAME, PDR_NAME, replay
from .waypoints import with_waypoints

PROGRESS_MIN_SECONDS = 120.0  # show a progress bar for recordings longer than this (on a TTY)


class _Progress:
    def __init__(self, total: int, enabled: bool, stream=None, width: int = 30):
        self.total = max(int(total), 1)
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self._last = 0.0
        self._t0 = time.perf_counter()

    def update(self, done: int, final: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not final and now - self._last < 0.2:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        n = int(round(frac * self.width))
        bar = "#" * n + "." * (self.width - n)
        self.stream.write(f"\r[{bar}] {100 * frac:5.1f}%  {done}/{self.total} samples  {now - self._t0:6.1f} s")
        if final:
            self.stream.write("\n")
        self.stream.flush()


class _OneLineParser(argparse.ArgumentParser):
    """Argument errors as one line (`tinyio-reckon: error: ...`, exit 2), like every other refusal."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _OneLineParser(
        prog="tinyio-reckon",
        description="Dead-reckon an IMU recording with an exported TinyIO ONNX model (streaming, ONNX Runtime).")
    p.add_argument("model", help="exported TinyIO .onnx model")
    p.add_argument("--input", "-i", required=True,
                   help="told by its content: RoNIN sequence folder / data.hdf5, an Android sensor log (.txt/.txt.gz, "
                        "Indoor Location Competition format), a Sensor Logger export (.zip or folder, iOS or Android), "
                        "a phyphox export (.zip, folder or CSV), or CSV / .csv.gz "
                        "t,gx,gy,gz,ax,ay,az[,qw,qx,qy,qz][,gt_x,gt_y] (iOS g units and sign recognised)")
    p.add_argument("--out", "-o", required=True, help="output trajectory CSV (t,x,y)")
    p.add_argument("--plot", help="also draw the trajectory (over ground truth) to this image (matplotlib)")
    p.add_argument("--step", type=int, help="inference step in samples (default: model metadata)")
    p.add_argument("--threads", type=int, default=1, help="ONNX Runtime intra-op threads (default 1)")
    p.add_argument("--window", type=int, help="window length, for models without metadata")
    p.add_argument("--rate", type=float, help="model sample rate in Hz, for models without metadata")
    p.add_argument("--max-gap", type=float, default=0.5,
                   help="gap in seconds after which the window buffer restarts (default 0.5)")
    p.add_argument("--orientation", choices=ORIENTATION_MODES, default="auto",
                   help="the phone's orientation sensor (phone), the 6-axis gyro + accelerometer filter (6axis), "
                        "or the phone's when it has one, else the filter (auto, the default)")
    p.add_argument("--waypoints", metavar="FILE",
                   help="sparse ground truth for any recording: CSV t,x,y (seconds on the recording's clock, "
                        "metres in any map frame); replaces the recording's own ground truth")
    p.add_argument("--baseline", choices=("pdr", "none"), default="pdr",
                   help="compare with the step counter and standing still where there is ground truth (pdr, "
                        "the default) or not (none)")
    p.add_argument("--step-length", choices=STEP_LENGTH_MODELS, default="fixed",
                   help="the step counter's step length: fixed 0.7 m (default) or linear in the cadence")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout instead of text")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--progress", dest="progress", action="store_true", default=None,
                   help="always show the progress bar (stderr)")
    g.add_argument("--no-progress", dest="progress", action="store_false", help="never show the progress bar")
    return p


def _error(msg: str) -> int:
    print(f"tinyio-reckon: error: {msg}", file=sys.stderr)
    return 2


def _aligned(xy, m):
    """``xy`` moved onto the ground truth with the rotation + translation of aligned metrics ``m``."""
    return metrics.apply_align(_rotation(m["rotation_deg"]), m["translation"], xy)


def _plot(path, t_est, pos, rec, title, res=None, baselines=None, steps=None):
    import matplotlib  # noqa: PLC0415 (lazy: optional)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(6, 6))
    label = "TinyIO (ONNX Runtime)"
    whole = baselines["whole"] if baselines else None
    aligned = bool(res and res.get("aligned"))
    if aligned and whole:  # onto the ground truth's frame with the comparison's own alignment
        pos = _aligned(pos, whole[MODEL_NAME])
        label += f", aligned (rotated {whole[MODEL_NAME]['rotation_deg']:.0f} deg)"
    elif aligned and "rotation_deg" in res:
        pos = _aligned(pos, res)
        label += f", aligned (rotated {res['rotation_deg']:.0f} deg)"
    if rec.has_gt and rec.gt_kind == "waypoints":
        ax.plot(rec.gt_xy[:, 0], rec.gt_xy[:, 1], "-", color="0.5", lw=0.6)
        ax.plot(rec.gt_xy[:, 0], rec.gt_xy[:, 1], "ks", ms=4, label="waypoints (ground truth)")
        for k, (x, y) in enumerate(rec.gt_xy, start=1):
            ax.annotate(str(k), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    elif rec.has_gt:
        ax.plot(rec.gt_xy[:, 0], rec.gt_xy[:, 1], "k-", lw=1.2, label="ground truth")
    if steps is not None and whole:
        xy = _aligned(steps.xy, whole[PDR_NAME]) if aligned else steps.xy
        ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=0.9, alpha=0.8,
                label=f"step counter ({steps.steps} steps)" + (", aligned" if aligned else ""))
    ax.plot(pos[:, 0], pos[:, 1], "-", color="tab:red", lw=1.2, label=label)
    ax.plot(pos[:1, 0], pos[:1, 1], "o", color="tab:green", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _rotation(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def format_waypoint_metrics(res: dict) -> str:
    """One line of waypoint metrics for a terminal."""
    return (f"waypoint error {res['waypoint_error']:.2f} m (median {res['waypoint_error_median']:.2f}, "
            f"RMS {res['waypoint_error_rms']:.2f}) vs zero velocity {res['zero_velocity_error']:.2f} m "
            f"(ratio {res['error_ratio']:.2f}); path length ratio {res['path_length_ratio']:.2f} at the "
            f"waypoints ({res['path_length_ratio_full']:.2f} full estimate); {res['waypoints']} waypoints, "
            f"{res['path_length_m']:.1f} m, map rotation {res['rotation_deg']:.1f} deg")


def format_aligned_metrics(res: dict) -> str:
    """One line of aligned metrics (dense ground truth in another frame) for a terminal."""
    return (f"aligned error {res['error']:.2f} m (median {res['error_median']:.2f}, RMS {res['error_rms']:.2f}) vs "
            f"standing still {res['zero_velocity_error']:.2f} m (ratio {res['error_ratio']:.2f}); path length ratio "
            f"{res['path_length_ratio']:.2f}; {res['points']} ground-truth points (every "
            f"{metrics.TRUTH_SPACING_S:g} s), {res['path_length_m']:.1f} m, rotation {res['rotation_deg']:.1f} deg")


def format_baselines(comparison: dict) -> List[str]:
    """The model vs the step counter vs standing still, whole walk and in pieces, as table lines."""
    whole, window = comparison["whole"], comparison["window"]
    head = (f"vs the baselines, each aligned onto the same {comparison['points']} ground-truth points "
            f"({comparison['truth']}; best 2-D rotation + translation)")
    piece = (f"{window['window_s']:g} s pieces ({window['pieces']}, each aligned)" if window else
             f"{metrics.WINDOW_S:g} s pieces (none: too short or too few points)")
    lines = [head, f"  {'':16s}{'whole walk: error m (/ still), path ratio':44s}{piece}"]

    def cell(m):
        return f"{m['error']:6.2f} ({m['error_ratio']:.2f}), path {m['path_length_ratio']:.2f}"

    for name, label in ((MODEL_NAME, "model"), (PDR_NAME, "step counter")):
        lines.append(f"  {label:16s}{cell(whole[name]):44s}{cell(window[name]) if window else '-'}")
    still_w = f"{window['standing_still']['error']:6.2f}" if window else "-"
    lines.append(f"  {'standing still':16s}{whole['standing_still']['error']:6.2f}{'':38s}{still_w}")
    steps = comparison.get("pdr")
    if steps:
        lines.append(f"  step counter: {steps['steps']} steps, {steps['distance_m']:.1f} m; {steps['definition']}")
    return lines


def main(argv: Optional[List[str]] = None) -> int:
    args = _parser().parse_args(argv)
    if args.plot:
        try:
            import matplotlib  # noqa: F401, PLC0415
        except ImportError:
            return _error("--plot needs matplotlib (pip install matplotlib)")
    if args.threads is not None and args.threads < 1:
        return _error("--threads must be >= 1")
    if args.step is not None and args.step < 1:
        return _error("--step must be >= 1")
    if not args.max_gap > 0 or args.max_gap == float("inf"):
        return _error("--max-gap must be a finite number > 0")
    if args.rate is not None and not (args.rate > 0 and args.rate < float("inf")):
        return _error("--rate must be a finite number > 0")
    if clash := overlap_problem({"--out": args.out, "--plot": args.plot}, {"the model": args.model,
                                                                              "the input": args.input}):
        return _error(clash)  # an output never overwrites the model or the recording (tinyio_runtime.overlap)

    try:
        rec = read_recording(args.input, orientation=args.orientation)
        if args.waypoints:
            rec = with_waypoints(rec, args.waypoints)
    except RecordingError as exc:
        return _error(str(exc))
    try:
        rk = DeadReckoner(args.model, step=args.step, threads=args.threads, window=args.window,
                          sample_rate_hz=args.rate, rotor=rec.rotor, max_gap_s=args.max_gap)
    except (FileNotFoundError, ModelMetadataError) as exc:
        return _error(str(exc))
    except ValueError as exc:
        return _error(str(exc).splitlines()[0])

    n = len(rec)
    show = args.progress if args.progress is not None else (
        rec.duration > PROGRESS_MIN_SECONDS and sys.stderr.isatty())
    prog = _Progress(n, bool(show))
    result = replay(rk, rec, progress=prog.update, baselines=args.baseline == "pdr",
                    step_length_model=args.step_length)
    prog.update(n, final=True)
    st = rk.stats
    if result is None:
        msg = (f"{args.input}: no position estimate: {st.samples_accepted} usable samples "
               f"(need at least one window of {rk.window} samples = {rk.window / rk.rate:g} s at {rk.rate:g} Hz "
               f"without gaps > {args.max_gap:g} s)")
        if st.dropped:
            msg += f"; {st.summary()}"
        return _error(msg)
    t_est, pos, origin, res, elapsed = result.t_est, result.pos, result.origin, result.metrics, result.elapsed_s
    est = t_est[1:]
    try:
        write_trajectory_csv(args.out, t_est, pos)
    except OSError as exc:
        return _error(f"{args.out}: cannot write ({exc.strerror or exc})")

    if args.plot:
        title = f"{rec.name}  ({os.path.basename(str(args.model))})"
        if res and "waypoint_error" in res:
            title += (f"\nwaypoint error {res['waypoint_error']:.2f} m (zero velocity "
                      f"{res['zero_velocity_error']:.2f} m)  path length ratio {res['path_length_ratio']:.2f}")
        elif res and res.get("aligned"):
            title += (f"\naligned error {res['error']:.2f} m (standing still {res['zero_velocity_error']:.2f} m)  "
                      f"path length ratio {res['path_length_ratio']:.2f}")
        elif res:
            title += f"\nATE {res['ate']:.2f} m  RTE {res['rte']:.2f} m  PDE {res['pde']:.3f}"
        if result.baselines:
            b = result.baselines["whole"]
            title += f"\nstep counter {b[PDR_NAME]['error']:.2f} m, aligned (path length ratio " \
                     f"{b[PDR_NAME]['path_length_ratio']:.2f})"
        try:
            _plot(args.plot, t_est, pos, rec, title, res, result.baselines, result.pdr)
        except (OSError, ValueError) as exc:
            return _error(f"{args.plot}: cannot draw the plot ({exc})")

    duration = rec.duration
    input_rate = timebase.estimate_rate_hz(rec.t)
    resampled = not timebase.is_at_rate(rec.t, rk.rate)
    summary = {
        "model": str(args.model), "input": str(args.input), "kind": rec.kind, "out": str(args.out),
        "plot": args.plot, "samples": n, "duration_s": duration, "estimates": int(est.shape[0]),
        "window": rk.window, "step": rk.step, "sample_rate_hz": rk.rate,
        "input_rate_hz": input_rate, "resampled": resampled, "dropped_nonfinite_by_reader": rec.dropped_nonfinite,
        "origin": origin.tolist(), "gt_kind": rec.gt_kind if rec.has_gt else None, "metrics": res,
        "baselines": result.baselines, "orientation": rec.meta.get("orientation"),
        "malformed_rows": rec.malformed_rows, "input_meta": rec.meta,
        "stats": st.as_dict(), "elapsed_s": elapsed,
        "realtime_factor": (duration / elapsed) if elapsed > 0 else None,
    }
    if args.json:
        print(json.dumps(summary, allow_nan=True))
        return 0
    rate_note = (f"at {input_rate:.4g} Hz, resampled to the model's {rk.rate:g} Hz" if resampled
                 else f"at {input_rate:.4g} Hz")
    print(f"{rec.kind} input {args.input}: {n} samples, {duration:.1f} s {rate_note}; "
          f"model window {rk.window} step {rk.step} @ {rk.rate:g} Hz")
    print(f"wrote {t_est.shape[0]} positions to {args.out}"
          + (f" and the plot to {args.plot}" if args.plot else "")
          + (f"  ({duration / elapsed:.0f}x real time)" if elapsed > 0 else ""))
    if res and "waypoint_error" in res:
        print(format_waypoint_metrics(res))
    elif res and res.get("aligned"):
        print(format_aligned_metrics(res))
        if res.get("unaligned"):
            u = res["unaligned"]
            print(f"(unaligned ATE {u['ate']:.3f} m, RTE {u['rte']:.3f} m, PDE {u['pde']:.4f}: meaningful only if "
                  f"the ground truth is in the orientation's world frame)")
    elif res:
        print(f"ATE {res['ate']:.3f} m   RTE {res['rte']:.3f} m   PDE {res['pde']:.4f}"
              f"   ({res['gt_points']} ground-truth points; unaligned: RoNIN's init rotor puts the estimate in the "
              f"ground truth's frame)")
    if result.baselines:
        print("\n".join(format_baselines(result.baselines)))
    elif rec.has_gt:
        print("ground truth does not overlap the estimate: no metrics")
    else:
        print("no ground truth: no metrics")
    input_report = st.summary()
    if rec.malformed_rows:
        what = "lines" if rec.kind == "android" else "CSV rows"
        input_report += f"; malformed {what} skipped: {rec.malformed_rows}"
    if rec.dropped_nonfinite:
        input_report += f"; non-finite frames dropped by the reader: {rec.dropped_nonfinite}"
    if rec.meta.get("orientation"):
        input_report += f"; orientation from {rec.meta['orientation']}"
        if rec.meta.get("orientation_note"):
            input_report += f" ({rec.meta['orientation_note']})"
    if rec.meta.get("ground_truth"):
        input_report += f"; ground truth: {rec.meta['ground_truth']}"
    if rec.meta.get("ignored"):
        input_report += "; ignored " + ", ".join(f"{k} x{n}" for k, n in rec.meta["ignored"].items())
    print(f"input: {input_report}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
