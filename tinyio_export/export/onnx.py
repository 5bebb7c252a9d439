"""ONNX export of the deploy model: dynamo exporter, pinned opset, full check, onnxsim, self-describing metadata.

The file contract (the runtime codes against it): input ``imu`` float32 ``[batch, 6, window]``, output
``velocity`` float32 ``[batch, 2]``, and ``tinyio.*`` model metadata properties (:func:`build_metadata`).
"""
from __future__ import annotations

import contextlib
import io
import json
import logging
import warnings
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import torch
from torch import nn

from .._version import __version__
from ..checkpoint import atomic_write
from ..nets import config_to_dict

# Opset 18: what torch's dynamo exporter emits natively (it silently keeps 18 when asked for 17 and its
# down-conversion fails), and what ONNX Runtime 1.32, its ORT-format converter and the NNAPI / CoreML
# EPs load. Checked after every export.
OPSET = 18
INPUT_NAME = "imu"
OUTPUT_NAME = "velocity"
BATCH_DIM = "batch"

CHANNELS = "gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z"
FRAME = "gravity_aligned_game_rv"
SAMPLE_RATE_HZ = 200
STEP = 10
UNITS = {
    "gyro": "rad/s",
    "accel": "m/s^2 (including gravity)",
    "velocity": "m/s (horizontal x, y of the gravity-aligned frame)",
}
METADATA_KEYS = (
    "tinyio.window", "tinyio.step", "tinyio.sample_rate_hz", "tinyio.channels", "tinyio.frame",
    "tinyio.units", "tinyio.config", "tinyio.source_sha256", "tinyio.version", "tinyio.precision", "tinyio.arch",
)


class ExportError(RuntimeError):
    """An export step produced something unusable (wrong opset, failed check, wrong I/O contract)."""


def build_metadata(config: Any, source_sha256: str | None, precision: str = "fp32",
                   extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The ``tinyio.*`` metadata of an exported file (all values strings, as ONNX metadata_props are)."""
    meta = {
        "tinyio.window": str(int(config.window)),
        "tinyio.step": str(STEP),
        "tinyio.sample_rate_hz": str(SAMPLE_RATE_HZ),
        "tinyio.channels": CHANNELS,
        "tinyio.frame": FRAME,
        "tinyio.units": json.dumps(UNITS, sort_keys=True),
        "tinyio.config": json.dumps(config_to_dict(config), sort_keys=True),
        "tinyio.source_sha256": source_sha256 or "",
        "tinyio.version": __version__,
        "tinyio.precision": precision,
        "tinyio.arch": str(config.arch),
    }
    meta.update({k: str(v) for k, v in (extra or {}).items()})
    return meta


def set_metadata(model: Any, metadata: Mapping[str, str]) -> Any:
    """Set (replace) the given keys in ``model.metadata_props``, keeping any other key; returns the model."""
    keep = {p.key: p.value for p in model.metadata_props if p.key not in metadata}
    del model.metadata_props[:]
    for key, value in {**keep, **metadata}.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, str(value)
    return model


def read_metadata(model: Any) -> dict[str, str]:
    return {p.key: p.value for p in model.metadata_props}


def opset_of(model: Any) -> int | None:
    """The default-domain (ai.onnx) opset the model imports."""
    for entry in model.opset_import:
        if entry.domain in ("", "ai.onnx"):
            return int(entry.version)
    return None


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


def check_io_contract(proto: Any, window: int, batch: int | None, in_channels: int = 6, out_dim: int = 2) -> None:
    """Raise ExportError unless the graph is imu float32 [batch|N, C, window] -> velocity float32 [batch|N, out_dim]."""
    from onnx import TensorProto

    def dims(value: Any) -> list[Any]:
        return [d.dim_value if d.HasField("dim_value") else d.dim_param for d in value.type.tensor_type.shape.dim]

    if len(proto.graph.input) != 1 or len(proto.graph.output) != 1:
        raise ExportError(f"expected one input and one output, got {len(proto.graph.input)} and {len(proto.graph.output)}")
    inp, out = proto.graph.input[0], proto.graph.output[0]
    b = BATCH_DIM if batch is None else batch
    want_in, want_out = [b, in_channels, window], [b, out_dim]
    if inp.name != INPUT_NAME or dims(inp) != want_in or inp.type.tensor_type.elem_type != TensorProto.FLOAT:
        raise ExportError(f"input is {inp.name} {dims(inp)}, expected {INPUT_NAME} float32 {want_in}")
    if out.name != OUTPUT_NAME or dims(out) != want_out or out.type.tensor_type.elem_type != TensorProto.FLOAT:
        raise ExportError(f"output is {out.name} {dims(out)}, expected {OUTPUT_NAME} float32 {want_out}")


def ort_session(path_or_bytes: Any, threads: int = 1) -> Any:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3
    source = str(path_or_bytes) if isinstance(path_or_bytes, Path) else path_or_bytes
    return ort.InferenceSession(source, sess_options=so, providers=["CPUExecutionProvider"])


def run_onnx(session: Any, x: np.ndarray) -> np.ndarray:
    name = session.get_inputs()[0].name
    return np.asarray(session.run(None, {name: np.ascontiguousarray(x, dtype=np.float32)})[0])


def simplify(proto: Any, probe: np.ndarray, *, fixed_batch: int | None) -> tuple[Any, dict[str, Any]]:
    """onnxsim with its own numeric check, then ours (max abs diff on `probe`); returns (model, report).

    The simplified model is kept only if both checks pass; onnxslim is tried too when it is installed and
    kept if it leaves fewer nodes and agrees as well.
    """
    import onnxsim

    report: dict[str, Any] = {"tool": f"onnxsim {getattr(onnxsim, '__version__', '?')}", "nodes_before": len(proto.graph.node)}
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


def topological_sort(graph: Any) -> None:
    """Reorder `graph.node` in place so every node follows the producers of its inputs (stable otherwise)."""
    available = {i.name for i in graph.input} | {i.name for i in graph.initializer} | {""}
    nodes, ordered = list(graph.node), []
    pending = nodes
    while pending:
        rest = []
        for node in pending:
            if all(name in available for name in node.input):
                ordered.append(node)
                available.update(node.output)
            else:
                rest.append(node)
        if len(rest) == len(pending):
            raise ExportError(f"graph has a cycle or a dangling input (at node {rest[0].name or rest[0].op_type})")
        pending = rest
    del graph.node[:]
    graph.node.extend(ordered)


def finish_onnx(proto: Any, path: Path, metadata: Mapping[str, str], *, opset: int = OPSET) -> dict[str, Any]:
    """Set metadata, run the full checker, check the opset again, and write `path` atomically."""
    import onnx

    set_metadata(proto, metadata)
    proto.doc_string = (f"TinyIO velocity regressor: {INPUT_NAME} float32 [batch, 6, window] "
                        f"({CHANNELS}; {FRAME}) -> {OUTPUT_NAME} float32 [batch, 2] m/s. See tinyio.* metadata.")
    proto.producer_name = "tinyio-export"
    proto.producer_version = metadata.get("tinyio.version", __version__)
    onnx.checker.check_model(proto, full_check=True)
    if opset_of(proto) != opset:
        raise ExportError(f"the model imports opset {opset_of(proto)}, not the pinned opset {opset}")
    atomic_write(path, lambda tmp: onnx.save(proto, str(tmp)))
    return {"opset": opset, "nodes": len(proto.graph.node)}


CHANNEL_MEAN_PREFIX = "channel_mean"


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


GRAPH_FORMS = ("cpu", "cpu-int8", "cpu-conv1d", "plain")


def export_onnx(deploy: nn.Module, path: Path, metadata: Mapping[str, str], probe: np.ndarray,
                workdir: Path, *, graph_form: str = "cpu") -> dict[str, Any]:
    """The fp32 ONNX file of the deploy model with a dynamic batch; returns a report for the manifest.

    ``graph_form="cpu"`` (default) writes the CPU graph form of `export.cpu_form` (conv blocks as 2-D
    convs, DPAA in fewer ops: same numbers, faster in ONNX Runtime); ``"cpu-int8"`` the same with DPAA
    in 2-D too and a per-sensor stem conv (the int8 file's source); ``"cpu-conv1d"`` the same with the
    1-D convs kept (the fp16 file's source); ``"plain"`` the model as torch traces it.
    """
    from .cpu_form import to_cpu_form

    if graph_form not in GRAPH_FORMS:
        raise ValueError(f"graph_form must be one of {GRAPH_FORMS}, not {graph_form!r}")
    config = deploy.config
    warnings_out: list[str] = []
    example = torch.from_numpy(np.ascontiguousarray(probe[:2], dtype=np.float32))
    graph_model = deploy if graph_form == "plain" else to_cpu_form(
        deploy, planar_convs=graph_form in ("cpu", "cpu-int8"), planar_attention=graph_form == "cpu-int8",
        per_sensor_stem=graph_form == "cpu-int8")
    rewrite_diff = 0.0
    if graph_model is not deploy:  # the rewrite must not change the numbers
        with torch.no_grad():
            x = torch.from_numpy(np.ascontiguousarray(probe, dtype=np.float32))
            reference = deploy(x)
            rewrite_diff = float((graph_model(x) - reference).abs().max())
        if rewrite_diff > 1e-5 * (1.0 + float(reference.abs().max())):
            raise ExportError(f"the CPU graph form changed the output by {rewrite_diff:.3g}")
    raw = torch_to_onnx(graph_model, example, workdir / "raw.onnx", dynamic_batch=True, warnings_out=warnings_out)
    rename_batch_dim(raw)
    simplified, simp = simplify(raw, probe, fixed_batch=None)
    rename_batch_dim(simplified)
    rewritten = channel_means_as_matmul(simplified)
    check_io_contract(simplified, config.window, None, config.in_channels, config.out_dim)
    info = finish_onnx(simplified, path, metadata)
    return {**info, "exporter": f"torch.onnx.export(dynamo=True) torch {torch.__version__}",
            "graph_form": graph_form, "graph_form_max_abs_diff": rewrite_diff,
            "simplify": simp, "channel_means_as_matmul": rewritten, "warnings": warnings_out}
