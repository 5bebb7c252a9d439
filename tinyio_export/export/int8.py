"""The `int8` format: ONNX Runtime static QDQ int8 of the int8 graph form, searched by `quantize.quantize_int8`
until its ATE is within the criterion, and given tolerances from its own measured error (docs/export.md)."""
from __future__ import annotations

import numpy as np

from ..data.check_windows import WINDOW_STEP, NoUsableWindows, crop_sequences, select_windows
from ..quantize import calibration_windows, default_ate_fn, quantize_int8
from ..util.runners import load_runner
from ..verify_rules import (
    INT8_ATE_CHANGE_PCT,
    int8_error_figures,
    project_bounds,
    trajectory_seconds_for,
    typical_speed,
)
from .errors import CheckFailed, ExportInputError
from .inputs import heldout_folder, load_sequences_for
from .manifest import max_diffs
from .onnx import export_onnx
from .step import ExportOptions, FormatContext

INT8_SOURCE_KEY = "source:cpu-int8-pre"  # `export.fresh`: the pre-processed float graph int8 quantizes
INT8_TOLERANCE_FACTOR = 1.5  # int8's max_abs tolerance = this x the max abs diff measured at export
# int8's median / p90 bounds: this x the file's own figures at export. Quantiles of a few hundred windows move
# with the choice of windows (the demo's p90: 0.0327 m/s on the export's 1024 windows, 0.0385 on verify's 256);
# 2 leaves room for that and stays below the 1.08 swap's 3.3x / 2.4x of the int8 figures (docs/ci.md).
INT8_SPREAD_FACTOR = 2.0


def _bound(measured: float, factor: float = INT8_TOLERANCE_FACTOR) -> float:
    """An int8 tolerance from a measured error: `factor` times it, 3 significant digits."""
    return float(f"{max(factor * measured, 1e-6):.3g}")


def write_int8(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `int8` format: quantized, its ATE criterion met, its tolerances measured on every window it was judged on."""
    src = ctx.built("onnx")
    calib = opts.calib_windows
    if calib is None or len(calib) == 0:
        raise ExportInputError("no calibration data: pass --calib DATA (a folder of RoNIN-layout sequences)")
    window = ctx.deploy.config.window
    basis = [calib]
    held_seqs = load_sequences_for(heldout_folder(opts.heldout_dir), "held-out")
    # the ATE on the crops verify judges an int8 file's trajectories on by default (verify_rules): one basis
    ate_fn = opts.ate_fn or default_ate_fn(crop_sequences(held_seqs, trajectory_seconds_for("int8"), window), window,
                                             WINDOW_STEP)
    if held_seqs:  # the bound must cover the data verify will check, whoever judges the ATE
        basis.append(calibration_windows(held_seqs, window, WINDOW_STEP, 512))
    # quantized from the CPU form made for it (export.cpu_form): DPAA in 2-D, one stem conv per sensor
    source = ctx.work / "int8_source.onnx"
    source_report = export_onnx(ctx.deploy, source, ctx.meta["fp32"], ctx.ref_x[:8], ctx.work,
                                graph_form=ctx.source("int8"))
    report = quantize_int8(source, ctx.path("int8"), calib, ate_fn=ate_fn, workdir=ctx.work / "int8",
                           metadata=ctx.meta["int8"], latency_runs=opts.latency_runs, max_excluded=opts.max_excluded,
                           tolerance_pct=INT8_ATE_CHANGE_PCT, reference_path=src, log=ctx.say)
    report["source_graph_form"] = source_report["graph_form"]
    report["calibration_data"] = str(opts.calib_path) if opts.calib_path else None
    ctx.keep(INT8_SOURCE_KEY, ctx.work / "int8" / "pre.onnx")  # the float graph verify reads the int8 file against
    if not report["criterion"]["met"]:
        if "reason" in report["criterion"]:
            raise CheckFailed(f"int8: the criterion is {report['criterion']['reason']}", quantization=report)
        raise CheckFailed(f"int8: ATE {report['int8_ate']:.4f} m is {report['ate_change_pct']:+.2f} % from the "
                          f"float model's {report['float_ate']:.4f} m (limit +-{INT8_ATE_CHANGE_PCT:g} %, with the "
                          "per-window error under the search's margin of the ceilings) or the per-window error is "
                          f"over that margin, even with "
                          f"{len(report['excluded_nodes'])} node(s) kept in float", quantization=report)
    check, tolerance = measured_tolerance(ctx, np.concatenate(basis), held_seqs, report["ate_change_pct"])
    return {"check": check, "tolerance": tolerance, "opset": report.pop("opset", None), "quantization": report,
            "_detail": f"{report['activation_type']} {report['calibration_method']}, "
                       f"ATE {report['ate_change_pct']:+.2f} %, {len(report['excluded_nodes'])} in float"}


def measured_tolerance(ctx: FormatContext, x: np.ndarray, held_seqs: list, ate_change_pct: float,
                       name: str = "int8") -> tuple[dict, dict]:
    """The staged int8 file `name`'s check and tolerances. The bound covers more than the reference set: every
    calibration (and held-out) window too, so a later check on other real windows measures a regression, not the
    quantization error itself."""
    check = ctx.check(name)
    want = ctx.reference(x)
    run = load_runner({"name": name, **ctx.slot(name)}, ctx.staging)
    y = run(x)
    wide = max_diffs(y, want)
    measured = max(check["max_abs_diff"], wide["max_abs_diff"])
    # the file's own per-window error distribution (what verify judges, verify_rules), on these windows and
    # on the windows verify picks from the held-out data by default; the larger of each figure
    spread = int8_error_figures(y, want)
    try:
        xv = select_windows(held_seqs, ctx.deploy.config.window, 256, 0)[0] if held_seqs else None
    except NoUsableWindows:  # no held-out sequence longer than a window
        xv = None
    ceilings = project_bounds("int8", typical_speed(want))
    if xv is not None:
        want_v = ctx.reference(xv)
        spread = {k: max(v, int8_error_figures(run(xv), want_v)[k]) for k, v in spread.items()}
        ceilings = project_bounds("int8", typical_speed(want_v))  # what verify's defaults judge by
    check.update(passed=True, ate_change_pct=ate_change_pct, data_windows=int(len(x)),
                 data_max_abs_diff=wide["max_abs_diff"],
                 data_max_rel_diff=wide["max_rel_diff"], data_error=spread)
    # a tolerance may only tighten the project's rule (verify ignores a looser one, with a warning nobody can act
    # on): each is capped at the project's ceiling for the typical speed of verify's default windows
    tolerance = {"max_abs": min(_bound(measured), ceilings["max_abs"]),
                 "p50_abs": min(_bound(spread["p50_abs"], INT8_SPREAD_FACTOR), ceilings["p50_abs"]),
                 "p90_abs": min(_bound(spread["p90_abs"], INT8_SPREAD_FACTOR), ceilings["p90_abs"]),
                 "ate_change_pct": INT8_ATE_CHANGE_PCT,
                 "rule": (f"max_abs = {INT8_TOLERANCE_FACTOR} x the largest max abs diff measured on this file "
                          f"(reference inputs and {len(x)} calibration/held-out windows); p50_abs / p90_abs = "
                          f"{INT8_SPREAD_FACTOR} x the larger median / 90th percentile per-window error on those "
                          "windows and on verify's default held-out windows; each capped at the project's rule "
                          "(verify_rules.project_bounds at the typical speed of those windows)")}
    return check, tolerance
