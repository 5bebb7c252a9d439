"""What an exported file *is*, read from the file itself: precision, input shape, graph form, metadata.

`verify` compares this with the manifest entry and with the slot (the project's artifact table), so a file
put in the wrong slot fails even when the manifest was edited to match it: the fp16 file as
`tinyio.int8.onnx`, the batch-1 mobile file as `tinyio.onnx`, an fp32 model in the int8 slot.

* precision is what the file computes with: the types of the weights its weight-bearing ops read (conv,
  matmul, gemm, fully-connected: through a DequantizeLinear or a Cast to the stored tensor); int8 when some of
  them compute in int8 (the searches keep a few layers in float), else fp16 when some compute in fp16, else
  fp32 (`weight_types`: elements per type). A tensor no such op reads does not count: an unused int8 tensor
  beside fp32 weights is an fp32 file. How many layers may stay in float is the structure check's
  (`verify.recompute`: the file must be what the search makes);
* ONNX (`.onnx`): precision as above, the input's dims (a named batch dim is dynamic),
  the rank of every Conv's weight (through DequantizeLinear in QDQ graphs), `tinyio.*` metadata_props;
* ORT format (`.ort`): the input's dims and type and the metadata, from an ONNX Runtime session;
* TorchScript / lite (`.pt`, `.ptl`, zip archives): the `tinyio.json` extra file and the storage types the
  archive's pickles name (read as bytes, never unpickled);
* Core ML (`.mlpackage`, a directory): the spec read without compiling it (`util.mlpackage`, any OS): model
  type, the input's and output's names, shapes and types, precision (float16 conv/linear weights: fp16), the
  conv ranks, the op types, the `tinyio.*` user-defined metadata; given the checkpoint's deploy weights, the
  package's conv/linear tensors against them;
* LiteRT (`.tflite`): the input tensor's dims and type, the weight ops' weight types and the metadata, from the
  flatbuffer (ai_edge_litert's schema; not read, and reported so, without the `litert` extra);
* ExecuTorch (`.pte`): not read (reported as such).
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any, Mapping

from .onnx_file import INPUT_NAME, OUTPUT_NAME
from .util import mlpackage
from .util.runs import ort_session

_QUANT_OPS = {"QuantizeLinear", "DequantizeLinear", "DynamicQuantizeLinear"}
_INT8_TYPES = ("INT8", "UINT8")
# ONNX ops that read weights, and the input that holds them
WEIGHT_INPUT = {"Conv": 1, "ConvTranspose": 1, "ConvInteger": 1, "QLinearConv": 3, "MatMul": 1, "MatMulInteger": 1,
                 "QLinearMatMul": 3, "Gemm": 1}
# LiteRT ops that read weights (input 1): also the ops dynamic-range int8 quantizes (`quantize.tflite`)
TFLITE_WEIGHT_OPS = ("CONV_2D", "DEPTHWISE_CONV_2D", "FULLY_CONNECTED", "TRANSPOSE_CONV", "BATCH_MATMUL")
_PRECISION_OF_TYPE = {"INT8": "int8", "UINT8": "int8", "FLOAT16": "fp16", "BFLOAT16": "fp16", "FLOAT": "fp32",
                      "FLOAT32": "fp32", "DOUBLE": "fp32", "FLOAT64": "fp32"}


def precision_by_weights(elements: dict[str, int]) -> str:
    """The precision of a file from the stored types of the weights its weight-bearing ops read: int8 when some
    are int8, else fp16 when some are fp16, else fp32 (module docstring)."""
    present = {_PRECISION_OF_TYPE.get(kind, kind.lower()) for kind, count in elements.items() if count}
    return next((p for p in ("int8", "fp16") if p in present), "fp32")


def onnx_weight_elements(graph: Any) -> dict[str, int]:
    """Elements of the weights each weight-bearing op reads, by the type they are stored in (through a
    DequantizeLinear or a Cast to the initializer)."""
    from onnx import TensorProto

    inits = {i.name: i for i in graph.initializer}
    producer = {out: node for node in graph.node for out in node.output}
    counts: dict[str, int] = {}
    for node in graph.node:
        index = WEIGHT_INPUT.get(node.op_type)
        if index is None or len(node.input) <= index:
            continue
        name, hops = node.input[index], 0
        while name not in inits and name in producer and hops < 4:  # DequantizeLinear(w_q) or Cast(w) of a constant
            source = producer[name]
            if source.op_type not in ("DequantizeLinear", "Cast", "Identity", "Reshape", "Transpose"):
                break
            name, hops = source.input[0], hops + 1
        if name in inits:
            tensor = inits[name]
            kind = TensorProto.DataType.Name(tensor.data_type)
            size = 1
            for dim in tensor.dims:
                size *= int(dim)
            counts[kind] = counts.get(kind, 0) + size
    return counts


# what each slot's file must be, beyond precision and batch (the manifest's table): graph forms in docs/export.md
SLOT_CONV_DIMS = {"mobile": {2}, "fp16": {1}, "int8": {2}, "coreml": {2}, "coreml-fp16": {2}}


def read_contents(path: str | Path, runtime: str, *, config: Any = None,
                  weights: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The facts of one artifact file: precision, batch ('dynamic' or an int), channels, window, conv_dims, metadata.

    A Core ML package is also held to the I/O contract of `config` (when given) and its weights compared with
    `weights` (`util.mlpackage.reference_weights` of the deploy model, when given): `problems` lists what differs."""
    path = Path(path)
    if runtime == "coreml":
        return _mlpackage_contents(path, config, weights)
    if runtime == "onnxruntime" and path.suffix == ".onnx":
        return _onnx_contents(path)
    if runtime == "onnxruntime":
        return _ort_contents(path)
    if runtime in ("torch.jit", "torch.lite"):
        return _torch_archive_contents(path)
    if runtime == "litert":
        return _tflite_contents(path)
    return {"read": False, "reason": f"the {runtime} format is not inspected"}


def _dims(shape_dims: Any) -> list[Any]:
    return [d.dim_param or "dynamic" if not d.HasField("dim_value") else int(d.dim_value) for d in shape_dims]


def _onnx_contents(path: Path) -> dict[str, Any]:
    import onnx
    from onnx import TensorProto

    model = onnx.load(str(path), load_external_data=False)
    graph = model.graph
    init_types = {TensorProto.DataType.Name(i.data_type) for i in graph.initializer}
    value_types = {TensorProto.DataType.Name(v.type.tensor_type.elem_type) for v in graph.value_info}
    weight_types = onnx_weight_elements(graph)
    precision = precision_by_weights(weight_types)
    unused_low = sorted((init_types | value_types) & {"INT8", "UINT8", "FLOAT16"} - set(weight_types))
    inits = {i.name: len(i.dims) for i in graph.initializer}
    dq_source = {n.output[0]: n.input[0] for n in graph.node if n.op_type == "DequantizeLinear"}
    conv_dims = set()
    for node in graph.node:
        if node.op_type in ("Conv", "QLinearConv", "ConvInteger"):
            weight = node.input[3] if node.op_type == "QLinearConv" else node.input[1]
            rank = inits.get(dq_source.get(weight, weight))
            if rank:
                conv_dims.add(rank - 2)
    inp = graph.input[0]
    dims = _dims(inp.type.tensor_type.shape.dim)
    input_type = TensorProto.DataType.Name(inp.type.tensor_type.elem_type)
    return {"read": True, "precision": precision, "weight_types": weight_types,
            "types_no_weight_op_reads": unused_low, "input_type": input_type, **_shape_facts(dims),
            "conv_dims": sorted(conv_dims), "ops": len(graph.node),
            "metadata": {p.key: p.value for p in model.metadata_props if p.key.startswith("tinyio.")}}


def _shape_facts(dims: list[Any]) -> dict[str, Any]:
    def fixed(i: int) -> Any:
        return dims[i] if len(dims) > i and isinstance(dims[i], int) and dims[i] > 0 else None

    batch = fixed(0) if fixed(0) is not None else "dynamic"
    return {"input_dims": dims, "batch": batch, "channels": fixed(1), "window": fixed(2)}


def _ort_contents(path: Path) -> dict[str, Any]:
    session = ort_session(Path(path))
    inp = session.get_inputs()[0]
    dims = [d if isinstance(d, int) and d > 0 else "dynamic" for d in inp.shape]
    meta = {k: v for k, v in session.get_modelmeta().custom_metadata_map.items() if k.startswith("tinyio.")}
    precision = {"tensor(float)": "fp32", "tensor(float16)": "fp16"}.get(inp.type, inp.type)
    return {"read": True, "precision_source": "metadata and input type", "input_type": inp.type,
            "precision": meta.get("tinyio.precision", precision), **_shape_facts(dims), "metadata": meta}


def _mlpackage_contents(path: Path, config: Any, weights: Mapping[str, Any] | None) -> dict[str, Any]:
    facts = mlpackage.read_package(path)
    weight_types: dict[str, int] = {}
    for array in facts["weights"].values():
        kind = {"float16": "FLOAT16", "float32": "FLOAT", "int8": "INT8", "uint8": "UINT8"}.get(str(array.dtype),
                                                                                             str(array.dtype))
        weight_types[kind] = weight_types.get(kind, 0) + int(array.size)
    precision = precision_by_weights(weight_types)
    inp = facts["inputs"][0] if facts["inputs"] else {}
    problems = []
    if config is not None:
        problems += mlpackage.contract_problems(facts, input_name=INPUT_NAME, output_name=OUTPUT_NAME,
                                                channels=config.in_channels, window=config.window,
                                                out_dim=config.out_dim)
    comparison = None
    if weights is not None:
        comparison = mlpackage.compare_weights(facts["weights"], weights, precision)
        problems += mlpackage.weight_problems(comparison)
        comparison = {k: (v[:5] if isinstance(v, list) else v) for k, v in comparison.items()}
    meta = {k: v for k, v in facts["metadata"]["user_defined"].items() if k.startswith("tinyio.")}
    return {"read": True, "precision": precision, "weight_types": weight_types, "model_type": facts["model_type"],
            "input_type": inp.get("type"), **_shape_facts(list(inp.get("shape") or [])),
            "outputs": facts["outputs"], "conv_dims": facts["conv_dims"], "ops": facts["ops"],
            "weights": comparison if comparison is not None else "not compared (no model given)",
            "problems": problems, "metadata": meta}


def _torch_archive_contents(path: Path) -> dict[str, Any]:
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        extra = next((n for n in names if n.endswith("extra/tinyio.json")), None)
        meta = json.loads(archive.read(extra)) if extra else {}
        pickles = b"".join(archive.read(n) for n in names if n.endswith(".pkl"))
    storages = {s for s in ("FloatStorage", "HalfStorage", "BFloat16Storage", "QInt8Storage", "QUInt8Storage",
                            "CharStorage", "ByteStorage") if s.encode() in pickles}
    if storages & {"QInt8Storage", "QUInt8Storage"}:
        precision = "int8"
    elif storages & {"HalfStorage", "BFloat16Storage"}:
        precision = "fp16"
    else:
        precision = "fp32"
    window = meta.get("tinyio.window")
    return {"read": True, "precision": precision, "storages": sorted(storages),
            "window": int(window) if str(window).isdigit() else None,
            "metadata": {k: v for k, v in meta.items() if k.startswith("tinyio.")}}


def _tflite_contents(path: Path) -> dict[str, Any]:
    """Input dims / type and precision of a `.tflite`, read from its flatbuffer without running it."""
    try:
        from ai_edge_litert import schema_py_generated as schema
    except ImportError:
        return {"read": False, "reason": "the litert format is not inspected here (ai-edge-litert not installed)"}
    data = path.read_bytes()
    if not schema.Model.ModelBufferHasIdentifier(data, 0):
        raise ValueError("not a TFLite flatbuffer (no TFL3 identifier)")
    model = schema.ModelT.InitFromPackedBuf(data, 0)
    graph = model.subgraphs[0]
    type_names = {v: k for k, v in vars(schema.TensorType).items() if not k.startswith("_")}

    def constant(buffer: Any) -> bool:  # inline data, or (files over 2 GB) data after the flatbuffer
        return (buffer.data is not None and len(buffer.data) > 0) or (getattr(buffer, "size", 0) or 0) > 0

    op_names = {v: k for k, v in vars(schema.BuiltinOperator).items() if not k.startswith("_")}
    weights: dict[str, int] = {}  # elements of the weights the weight ops read, by stored type
    for op in graph.operators:
        code = model.operatorCodes[op.opcodeIndex]
        if op_names.get(max(code.builtinCode, code.deprecatedBuiltinCode)) not in TFLITE_WEIGHT_OPS or \
                len(op.inputs) < 2:
            continue
        tensor = graph.tensors[op.inputs[1]]
        if tensor.buffer and constant(model.buffers[tensor.buffer]):
            kind = type_names.get(tensor.type, str(tensor.type))
            size = 1
            for dim in (tensor.shape if tensor.shape is not None else []):
                size *= int(dim)
            weights[kind] = weights.get(kind, 0) + size
    precision = precision_by_weights(weights)
    inp = graph.tensors[graph.inputs[0]]
    dims = [int(d) if d > 0 else "dynamic" for d in (inp.shapeSignature if inp.shapeSignature is not None
                                                     else inp.shape)]
    return {"read": True, "precision": precision, "input_type": type_names.get(inp.type, str(inp.type)),
            "weight_types": weights, **_shape_facts(dims), "ops": len(graph.operators),
            "metadata": {m.name.decode(): bytes(model.buffers[m.buffer].data).decode("utf-8", "replace")
                         for m in (model.metadata or []) if m.name.decode().startswith("tinyio.")}}


def identity_problems(entry: Mapping[str, Any], slot: Mapping[str, Any] | None, contents: Mapping[str, Any],
                      config: Any, source_sha256: str | None) -> list[str]:
    """Every way the file differs from its manifest entry, its slot, and the checkpoint's config (empty: none)."""
    if not contents.get("read"):
        return []
    problems = list(contents.get("problems") or [])  # what the reader itself found (a package's contract, weights)
    name = entry.get("name")
    want_precision = (slot or {}).get("precision", entry.get("precision"))
    for label, value in (("the manifest", entry.get("precision")), (f"the {name} slot", want_precision)):
        if contents["precision"] != value:
            problems.append(f"the file is {contents['precision']}, {label} says {value}")
    meta = contents.get("metadata", {})
    if meta.get("tinyio.precision") not in (None, want_precision):
        problems.append(f"its metadata says precision {meta['tinyio.precision']}, the {name} slot is {want_precision}")
    if "batch" in contents:
        want_batch = (slot or {}).get("batch", entry.get("batch"))
        for label, value in (("the manifest", entry.get("batch")), (f"the {name} slot", want_batch)):
            if contents["batch"] != value:
                problems.append(f"input batch is {contents['batch']}, {label} says {value}")
        if contents.get("channels") not in (None, config.in_channels):
            problems.append(f"input has {contents['channels']} channels, the checkpoint {config.in_channels}")
    meta_window = str(meta.get("tinyio.window", ""))
    window = contents.get("window") or (int(meta_window) if meta_window.isdigit() else None)
    if window is not None and window != int(config.window):
        problems.append(f"input window is {window} frames, the checkpoint's is {config.window}")
    want_dims = SLOT_CONV_DIMS.get(str(name))
    have_dims = set(contents.get("conv_dims") or ())
    if want_dims is not None and have_dims and have_dims != want_dims:
        shown = lambda dims: "/".join(f"{d}-D" for d in sorted(dims))  # noqa: E731
        problems.append(f"its convs are {shown(contents['conv_dims'])}, the {name} slot's graph form has "
                        f"{shown(want_dims)} convs")
    if source_sha256 and meta.get("tinyio.source_sha256") not in (None, "", source_sha256):
        problems.append(f"its metadata names another source checkpoint ({meta['tinyio.source_sha256'][:12]}…)")
    return problems
