"""ONNX export of the deploy model: dynamo exporter, pinned opset, full check, onnxsim, self-describing metadata.

The file contract (the runtime codes against it): input ``imu`` float32 ``[batch, 6, window]``, output
``velocity`` float32 ``[batch, 2]``, and ``tinyio.*`` model metadata properties (:func:`build_metadata`).
"""
from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import torch
from torch import nn

from ..forms import CPU, ONNX_FORMS, PLAIN, GraphForm
from ..forms import graph_form as graph_form_of
from ..onnx_file import (
    BATCH_DIM,
    CHANNEL_MEAN_PREFIX,
    INPUT_NAME,
    OPSET,
    OUTPUT_NAME,
    ExportError,
    check_io_contract,
    finish_onnx,
    opset_of,
)
from ..util.runs import ort_session, run_onnx
from .cpu_form import to_cpu_form
from .rewrite import checked_rewrite
from .step import ExportOptions, FormatContext


@contextlib.contextmanager
def quiet_export(record: list[str]) -> Iterator[None]:
    """Silence the exporter's stdout chatter and logging and record its warnings (one line each) in `record`."""
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")]
    levels = [lg.level for lg in loggers]
    out = io.StringIO()
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(out):
            warnings.simplefilter("always")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
    seen = set()
    for w in caught:
        line = f"{w.category.__name__}: {' '.join(str(w.message).split())}"[:300]
        if line not in seen:
            seen.add(line)
            record.append(line)


def torch_to_onnx(model: nn.Module, example: torch.Tensor, path: Path, *, dynamic_batch: bool,
                  opset: int = OPSET, warnings_out: list[str] | None = None) -> Any:
    """Export with the dynamo exporter to `path` (a temporary name is the caller's business); returns the ModelProto."""
    import onnx

    record: list[str] = [] if warnings_out is None else warnings_out
    kwargs: dict[str, Any] = {}
    if dynamic_batch:
        kwargs["dynamic_shapes"] = {next(iter(_forward_arg_names(model))): {0: torch.export.Dim(BATCH_DIM)}}
    with quiet_export(record), torch.no_grad():
        torch.onnx.export(
            model.eval(), (example,), str(path), input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
            opset_version=opset, dynamo=True, external_data=False, verbose=False, **kwargs,
        )
    proto = onnx.load(str(path))
    got = opset_of(proto)
    if got != opset:
        raise ExportError(f"the exporter wrote opset {got}, not the pinned opset {opset}")
    return proto


def _forward_arg_names(model: nn.Module) -> list[str]:
    import inspect

    params = [p for p in inspect.signature(model.forward).parameters.values() if p.kind != p.VAR_KEYWORD]
    return [p.name for p in params]


def rename_batch_dim(proto: Any) -> None:
    """Name the dynamic batch dimension of the graph input and output `batch` (the exporter may call it s0)."""
    for value in (*proto.graph.input, *proto.graph.output):
        dim = value.type.tensor_type.shape.dim[0]
        if dim.HasField("dim_param"):
            dim.dim_param = BATCH_DIM


def simplify(proto: Any, probe: np.ndarray, *, fixed_batch: int | None) -> tuple[Any, dict[str, Any]]:
    """onnxsim with its own numeric check, then ours (max abs diff on `probe`); returns (model, report).

    The simplified model is kept only if both checks pass; onnxslim is tried too when it is installed and
    kept if it leaves fewer nodes and agrees as well.
    """
    import onnxsim

    report: dict[str, Any] = {
        "tool": f"onnxsim {getattr(onnxsim, '__version__', '?')}",
        "nodes_before": len(proto.graph.node),
    }
    before = ort_session(proto.SerializeToString())
    probe = probe[:fixed_batch] if fixed_batch else probe
    reference = run_onnx(before, probe)
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        shapes = None if fixed_batch else {INPUT_NAME: list(probe.shape)}
        simplified, ok = onnxsim.simplify(proto, check_n=3, test_input_shapes=shapes)
    diff = float(np.max(np.abs(run_onnx(ort_session(simplified.SerializeToString()), probe) - reference)))
    report.update(onnxsim_check=bool(ok), max_abs_diff=diff, nodes_after=len(simplified.graph.node))
    if not ok or diff > 1e-5:
        report["kept"] = "original (the simplified graph failed a numeric check)"
        simplified = proto
    else:
        report["kept"] = "onnxsim"
    try:
        import onnxslim  # optional
    except ImportError:
        report["onnxslim"] = "not installed"
    else:  # pragma: no cover - depends on the environment
        try:
            slim = onnxslim.slim(simplified)
            slim_diff = float(np.max(np.abs(run_onnx(ort_session(slim.SerializeToString()), probe) - reference)))
            better = len(slim.graph.node) < len(simplified.graph.node) and slim_diff <= 1e-5
            report["onnxslim"] = {"nodes": len(slim.graph.node), "max_abs_diff": slim_diff, "kept": better}
            if better:
                simplified, report["kept"] = slim, "onnxslim"
        except Exception as exc:
            report["onnxslim"] = f"failed: {str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__}"
    return simplified, report


def channel_means_as_matmul(proto: Any) -> int:
    """Rewrite each ReduceMean over the channel axis (keepdims) as a product with a constant 1/C row.

    ONNX Runtime's CPU ReduceMean over the channel axis sums in another order at batch 1 than at batch N
    (1 ulp on ~10 % of DPAA's outputs), so a phone's stream (batch 1) and the offline path (one batch)
    drift apart by ~1e-8 m; a product with a constant gives the same bits at every batch size. A [B, C, L]
    input becomes MatMul(ones(1, C) / C, x) (`channel_mean_matmul_*`, kept float by int8), a [B, C, 1, L]
    one (the int8 source's planar DPAA) a 1x1 Conv with weight 1/C and no bias (`channel_mean_conv_*`,
    which int8 quantizes like the convs around it). The profiler counts both as the mean they are.
    Returns the number of nodes rewritten.
    """
    import onnx
    from onnx import helper, numpy_helper

    inferred = onnx.shape_inference.infer_shapes(proto)
    shapes = {}
    for vi in (*inferred.graph.value_info, *inferred.graph.input, *inferred.graph.output):
        dims = vi.type.tensor_type.shape.dim
        shapes[vi.name] = [d.dim_value if d.HasField("dim_value") else None for d in dims]
    consts = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    nodes, count = [], 0
    for node in proto.graph.node:
        shape = shapes.get(node.input[0]) if node.input else None
        if node.op_type == "ReduceMean" and shape is not None and len(shape) in (3, 4) and shape[1]:
            attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
            axes = attrs.get("axes")
            if axes is None and len(node.input) > 1 and node.input[1] in consts:
                axes = consts[node.input[1]].tolist()
            if list(np.atleast_1d(axes)) in ([1], [1 - len(shape)]) and attrs.get("keepdims", 1) == 1:
                channels = int(shape[1])
                if len(shape) == 3:
                    name = f"{CHANNEL_MEAN_PREFIX}_matmul_{count}"
                    weight = np.full((1, channels), 1.0 / channels, np.float32)
                    new = helper.make_node("MatMul", [f"{name}_weight", node.input[0]], list(node.output), name=name)
                else:
                    name = f"{CHANNEL_MEAN_PREFIX}_conv_{count}"
                    weight = np.full((1, channels, 1, 1), 1.0 / channels, np.float32)
                    new = helper.make_node("Conv", [node.input[0], f"{name}_weight"], list(node.output), name=name,
                                           kernel_shape=[1, 1])
                proto.graph.initializer.append(numpy_helper.from_array(weight, f"{name}_weight"))
                nodes.append(new)
                count += 1
                continue
        nodes.append(node)
    del proto.graph.node[:]
    proto.graph.node.extend(nodes)
    used = {name for node in proto.graph.node for name in node.input}
    kept = [i for i in proto.graph.initializer if i.name in used]
    del proto.graph.initializer[:]
    proto.graph.initializer.extend(kept)
    return count


def export_onnx(deploy: nn.Module, path: Path, metadata: Mapping[str, str], probe: np.ndarray,
                workdir: Path, *, graph_form: GraphForm | str = CPU) -> dict[str, Any]:
    """The fp32 ONNX file of the deploy model in `graph_form` (`forms.ONNX_FORMS`, default `forms.CPU`) with a
    dynamic batch; returns a report for the manifest. Every form computes the deploy model's numbers (checked)."""
    form = graph_form_of(graph_form)
    if form not in ONNX_FORMS:
        raise ValueError(f"graph_form must be one of {', '.join(f.name for f in ONNX_FORMS)}, not {form.name!r}")
    config = deploy.config
    warnings_out: list[str] = []
    example = torch.from_numpy(np.ascontiguousarray(probe[:2], dtype=np.float32))
    graph_model = deploy if form == PLAIN else to_cpu_form(deploy, form)
    rewrite_diff = 0.0
    if graph_model is not deploy:
        rewrite_diff = checked_rewrite(deploy, graph_model, probe, "CPU graph form", atol=1e-5, rtol=1e-5)
    raw = torch_to_onnx(graph_model, example, workdir / "raw.onnx", dynamic_batch=True, warnings_out=warnings_out)
    rename_batch_dim(raw)
    simplified, simp = simplify(raw, probe, fixed_batch=None)
    rename_batch_dim(simplified)
    rewritten = channel_means_as_matmul(simplified)
    check_io_contract(simplified, config.window, None, config.in_channels, config.out_dim)
    info = finish_onnx(simplified, path, metadata)
    return {**info, "exporter": f"torch.onnx.export(dynamo=True) torch {torch.__version__}",
            "graph_form": form.name, "graph_form_max_abs_diff": rewrite_diff,
            "simplify": simp, "channel_means_as_matmul": rewritten, "warnings": warnings_out}


def write_onnx(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `onnx` format: the fp32 file in its CPU graph form, checked on the reference inputs."""
    report = export_onnx(ctx.deploy, ctx.path("onnx"), ctx.meta["fp32"], ctx.ref_x[:8], ctx.work,
                         graph_form=ctx.source("onnx"))
    check, tol = ctx.fixed_check("onnx")
    opset = report.pop("opset")
    return {"check": check, "tolerance": tol, "opset": opset, "onnx_export": report,
            "_detail": f"opset {opset}, {report['nodes']} nodes, max diff {check['max_abs_diff']:.2g}"}
