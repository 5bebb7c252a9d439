"""The ONNX file contract every exported .onnx keeps and every reader checks: input and output names, the pinned
opset, the `tinyio.*` metadata, the node names the exporter's rewrites give; and how a finished file is written
(metadata set, full checker, opset checked, atomic). Shared by export, quantization and profiling."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

from ._version import __version__
from .nets import config_to_dict
from .util.files import atomic_write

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


CHANNEL_MEAN_PREFIX = "channel_mean"  # the MatMul / Conv nodes that compute DPAA's channel mean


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


def check_io_contract(proto: Any, window: int, batch: int | None, in_channels: int = 6, out_dim: int = 2) -> None:
    """Raise ExportError unless the graph is imu float32 [batch|N, C, window] -> velocity float32 [batch|N, out_dim]."""
    from onnx import TensorProto

    def dims(value: Any) -> list[Any]:
        return [d.dim_value if d.HasField("dim_value") else d.dim_param for d in value.type.tensor_type.shape.dim]

    if len(proto.graph.input) != 1 or len(proto.graph.output) != 1:
        raise ExportError(
            f"expected one input and one output, got {len(proto.graph.input)} and {len(proto.graph.output)}"
        )
    inp, out = proto.graph.input[0], proto.graph.output[0]
    b = BATCH_DIM if batch is None else batch
    want_in, want_out = [b, in_channels, window], [b, out_dim]
    if inp.name != INPUT_NAME or dims(inp) != want_in or inp.type.tensor_type.elem_type != TensorProto.FLOAT:
        raise ExportError(f"input is {inp.name} {dims(inp)}, expected {INPUT_NAME} float32 {want_in}")
    if out.name != OUTPUT_NAME or dims(out) != want_out or out.type.tensor_type.elem_type != TensorProto.FLOAT:
        raise ExportError(f"output is {out.name} {dims(out)}, expected {OUTPUT_NAME} float32 {want_out}")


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
