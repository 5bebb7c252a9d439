"""The `fp16` format: float16 weights and compute with float32 I/O, converted from the 1-D conv graph form (ONNX
Runtime's fp16 2-D conv kernels round differently), with as few leading layers in float32 as the bound needs
(`quantize.search_fp16`); the manifest's `search_ran` says whether the all-fp16 file missed and the search ran."""
from __future__ import annotations

from ..onnx_file import OPSET
from ..quantize import FP16_SEARCH_MARGIN, search_fp16
from ..verify_rules import FIXED
from .errors import CheckFailed
from .onnx import export_onnx
from .step import ExportOptions, FormatContext

FP16_SOURCE_KEY = "source:cpu-conv1d"  # `export.fresh`: the graph fp16 converts


def write_fp16(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `fp16` format, searched on the reference, calibration and held-out windows and the edge cases."""
    ctx.built("onnx")  # the base export's failure is reported under fp16 too
    source = ctx.work / "fp16_source.onnx"
    source_report = export_onnx(ctx.deploy, source, ctx.meta["fp32"], ctx.ref_x[:8], ctx.work,
                                graph_form=ctx.source("fp16"))
    ctx.keep(FP16_SOURCE_KEY, source)  # the float graph verify converts again with the file's float32 layers
    windows, edge = ctx.search_windows(opts)
    tolerance = FIXED["fp16"]["max_abs"]
    report = search_fp16(source, ctx.path("fp16"), ctx.meta["fp16"], windows=windows,
                         reference=ctx.reference(windows), edge_windows=edge, edge_reference=ctx.reference(edge),
                         tolerance=tolerance, log=ctx.say)
    report["source_graph_form"] = source_report["graph_form"]
    # the float32-layers search is the fallback: it ran only when the all-fp16 file missed the margin
    report["search_ran"] = len(report["trials"]) > 1
    where = f"on {len(windows)} reference, calibration and held-out windows"
    if not report["within_bound"]:
        raise CheckFailed(f"fp16: max |dv| {report['max_abs']:.3g} m/s (edge cases {report['edge_max_scaled']:.3g} "
                          f"scaled) {where} exceeds {tolerance:g} even with the first "
                          f"{len(report['float32_layers'])} layer(s) in float32", fp16_conversion=report)
    check, tol = ctx.fixed_check("fp16")
    kept = report["float32_layers"]
    detail = f"max diff {check['max_abs_diff']:.2g}" + (f", {len(kept)} layer(s) in float32 (searched)" if kept
                                                         else ", all fp16")
    if not report["met"]:
        report["warning"] = (f"max |dv| {report['max_abs']:.3g} m/s {where}: within the {tolerance:g} bound but "
                             f"not its {FP16_SEARCH_MARGIN:g} x margin; other data may exceed it")
        ctx.say(f"warning: {report['warning']}")
        detail += " (within the bound, not the margin)"
    return {"check": check, "tolerance": tol, "opset": report.pop("opset", OPSET), "fp16_conversion": report,
            "_detail": detail}
