"""A Core ML package (`.mlpackage`, a directory) read without running it: what any OS can check.

coremltools converts and reads packages on Linux, but its runtime binding (`libcoremlpython`) ships for
macOS only, so a prediction needs macOS. Read here: the spec (`Data/com.apple.CoreML/model.mlmodel`, through
`MLModel(path, skip_model_load=True)`), its inputs, outputs and metadata, the ML Program's op types, and the
const tensors its `conv` and `linear` ops read (the blobs in `weights/weight.bin`, through coremltools' MIL
reader). coremltools is an optional extra: it is imported inside the functions that need it.

The converter names a const after the torch attribute it came from: `net.stem.fused.weight` of the traced
wrapper becomes `net_stem_fused_weight` (`net_stem_fused_weight_to_fp16` when cast for fp16 compute), so a
package's weights are compared with a model's by those names (`compare_weights`).
"""
from __future__ import annotations

import contextlib
import io
import logging
import sys
from collections import Counter
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

PACKAGE_SUFFIX = ".mlpackage"
WEIGHT_PREFIX = "net"  # the attribute of the traced wrapper that holds the network (its consts' name prefix)
FP16_SUFFIX = "_to_fp16"
WEIGHT_OPS = ("conv", "linear")
NEEDS_MACOS = "needs macOS (Core ML predicts only on Apple platforms)"


def can_predict() -> str | None:
    """None when Core ML can run a prediction here (macOS), else why not."""
    return None if sys.platform == "darwin" else NEEDS_MACOS


class _Lines(logging.Handler):
    def __init__(self, lines: list[str]) -> None:
        super().__init__(logging.INFO)
        self.lines = lines

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(f"{record.levelname}: {record.getMessage().splitlines()[0][:300]}")


@contextlib.contextmanager
def quiet_coremltools() -> Iterator[list[str]]:
    """Keep coremltools' log lines (e.g. 'Failed to load _MLModelProxy' off macOS, its untested-torch warning) in
    the yielded list and its progress bars (tqdm, on stderr) out of the console."""
    lines: list[str] = []
    logger = logging.getLogger("coremltools")
    handler, propagate = _Lines(lines), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            yield lines
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def is_package(path: str | Path) -> bool:
    """Whether `path` is a package directory (`*.mlpackage`)."""
    path = Path(path)
    return path.suffix == PACKAGE_SUFFIX and path.is_dir()


def _spec(path: Path) -> tuple[Any, Any]:
    """The MLModel (not compiled or loaded for prediction) and its spec; ValueError when `path` is no package."""
    if not is_package(path):
        raise ValueError(f"{path.name} is not an .mlpackage directory")
    with quiet_coremltools():
        import coremltools as ct

        model = ct.models.MLModel(str(path), skip_model_load=True)
    return model, model.get_spec()


def _feature(desc: Any) -> dict[str, Any]:
    from coremltools.proto import FeatureTypes_pb2

    kind = desc.type.WhichOneof("Type")
    if kind != "multiArrayType":
        return {"name": desc.name, "kind": kind}
    array = desc.type.multiArrayType
    dtype = FeatureTypes_pb2.ArrayFeatureType.ArrayDataType.Name(array.dataType)
    return {"name": desc.name, "kind": kind, "shape": [int(d) for d in array.shape], "type": dtype}


def _program(model: Any, spec: Any) -> Any:
    """The ML Program as coremltools' MIL objects (its const values read from the weight file)."""
    with quiet_coremltools():
        from coremltools.converters.mil.frontend.milproto.load import load as load_mil

        return load_mil(spec, spec.specificationVersion, model.weights_dir)


def _weight_name(var: Any) -> str:
    name = str(var.op.name)
    return name[: -len(FP16_SUFFIX)] if name.endswith(FP16_SUFFIX) else name


def read_package(path: str | Path) -> dict[str, Any]:
    """What the package says it is: model type, spec version, inputs, outputs, metadata, op types (consts apart),
    and the `conv`/`linear` ops' weight and bias tensors by const name (`weights`, numpy arrays)."""
    path = Path(path)
    model, spec = _spec(path)
    kind = spec.WhichOneof("Type")
    facts: dict[str, Any] = {
        "model_type": kind, "specification_version": int(spec.specificationVersion),
        "inputs": [_feature(d) for d in spec.description.input],
        "outputs": [_feature(d) for d in spec.description.output],
        "metadata": {"author": spec.description.metadata.author,
                     "version": spec.description.metadata.versionString,
                     "description": spec.description.metadata.shortDescription,
                     "user_defined": dict(spec.description.metadata.userDefined)},
    }
    if kind != "mlProgram":
        return {**facts, "ops": {}, "weights": {}, "weight_ops": 0, "conv_dims": []}
    program = _program(model, spec)
    ops: Counter = Counter()
    weights: dict[str, np.ndarray] = {}
    weight_ops, conv_dims = 0, set()
    for function in program.functions.values():
        for op in function.operations:
            if op.op_type != "const":
                ops[op.op_type] += 1
            if op.op_type not in WEIGHT_OPS:
                continue
            weight_ops += 1
            if op.op_type == "conv" and op.weight.shape is not None:
                conv_dims.add(len(op.weight.shape) - 2)
            for var in (op.weight, getattr(op, "bias", None)):
                if var is not None and var.val is not None:
                    weights[_weight_name(var)] = np.asarray(var.val)
    return {**facts, "ops": dict(sorted(ops.items())), "weights": weights, "weight_ops": weight_ops,
            "conv_dims": sorted(conv_dims)}


def precision_of(facts: Mapping[str, Any]) -> str:
    """fp16 when the conv/linear weights are stored as float16 (fp16 compute), else fp32."""
    dtypes = {str(w.dtype) for w in facts["weights"].values()}
    return "fp16" if "float16" in dtypes else "fp32"


def contract_problems(facts: Mapping[str, Any], *, input_name: str, output_name: str, channels: int, window: int,
                      out_dim: int) -> list[str]:
    """How the package's model type, input and output differ from `input_name` float32 [1, channels, window] ->
    `output_name` float32 [1, out_dim] in an ML Program (empty: they do not)."""
    problems = []
    if facts["model_type"] != "mlProgram":
        problems.append(f"the model is a {facts['model_type']}, not an ML Program")
    want_in = {"name": input_name, "kind": "multiArrayType", "shape": [1, channels, window], "type": "FLOAT32"}
    want_out = {"name": output_name, "kind": "multiArrayType", "shape": [1, out_dim], "type": "FLOAT32"}
    for label, have, want in (("input", facts["inputs"], want_in), ("output", facts["outputs"], want_out)):
        if have != [want]:
            shown = ", ".join(f"{f['name']} {f.get('type', f['kind'])} {f.get('shape', '')}" for f in have) or "none"
            problems.append(f"{label} is {shown}, expected {want['name']} FLOAT32 {want['shape']}")
    return problems


def reference_weights(model: Any, prefix: str = WEIGHT_PREFIX) -> dict[str, np.ndarray]:
    """The weights and biases of every Conv1d/Conv2d/Linear of a torch model, by the const name the converter gives
    them when the model is traced as attribute `prefix` of a wrapper (`net.stem.fused.weight` -> `net_stem_...`)."""
    from torch import nn

    out: dict[str, np.ndarray] = {}
    for name, module in model.named_modules():
        if not isinstance(module, (nn.Conv1d, nn.Conv2d, nn.Linear)):
            continue
        for attr in ("weight", "bias"):
            tensor = getattr(module, attr, None)
            if tensor is not None:
                key = ".".join(part for part in (prefix, name, attr) if part)
                out[key.replace(".", "_")] = tensor.detach().cpu().numpy().astype(np.float32)
    return out


FP32_SLACK = 1e-6  # x the tensor's max |w|: another machine's fusion of the same checkpoint may differ by a few ulps
FP16_HALF_ULP, FP16_SUBNORMAL_HALF_STEP = 2.0 ** -11, 2.0 ** -25  # round to nearest: relative, and below 2^-14


def compare_weights(package: Mapping[str, np.ndarray], reference: Mapping[str, np.ndarray],
                    precision: str) -> dict[str, Any]:
    """Every reference tensor against the package's of the same name, reshaped to the reference's shape (the
    2-D form's (O, I, 1, k) holds the deploy model's (O, I, k)).

    fp32: float32, each element within 1e-6 x the tensor's max |w| (`bit_exact` says whether all are equal);
    fp16: float16, each element within its float16 rounding (2^-11 |w|, 2^-25 below the normal range) plus that
    slack. Also names the tensors either side lacks. `passed` when nothing is missing, unknown or different."""
    half = precision == "fp16"
    want_dtype = np.float16 if half else np.float32
    missing, differ, compared, exact = [], [], 0, True
    max_abs = max_rel = 0.0
    for name, want in reference.items():
        got = package.get(name)
        if got is None:
            missing.append(name)
            continue
        if got.size != want.size:
            differ.append({"name": name, "problem": f"shape {list(got.shape)} vs {list(want.shape)}"})
            continue
        got = np.asarray(got).reshape(want.shape)
        compared += 1
        got64, want64 = got.astype(np.float64), want.astype(np.float64)
        diff = np.abs(got64 - want64)
        scale = float(np.abs(want64).max(initial=0.0))
        bound = FP32_SLACK * scale + (FP16_HALF_ULP * np.abs(want64) + FP16_SUBNORMAL_HALF_STEP if half else 0.0)
        max_abs = max(max_abs, float(diff.max(initial=0.0)))
        floor = 2.0 ** -14 if half else 1e-30  # relative to |w|, floored at float16's smallest normal in fp16
        max_rel = max(max_rel, float((diff / np.maximum(np.abs(want64), floor)).max(initial=0.0)))
        exact = exact and np.array_equal(got, want.astype(want_dtype))
        if got.dtype != want_dtype:
            differ.append({"name": name, "problem": f"stored as {got.dtype}, expected {np.dtype(want_dtype)}"})
        elif not np.all(diff <= bound):
            worst = int(np.argmax(diff - bound))
            differ.append({"name": name, "problem": f"element {worst} is {got.flat[worst]:.6g}, the model's "
                                                    f"{want.flat[worst]:.6g} (|dw| {diff.flat[worst]:.3g})"})
    unknown = sorted(set(package) - set(reference))
    rule = ("float16, within float16 rounding of the model's weights" if half
            else "float32, within 1e-6 x each tensor's max |w|")
    return {"precision": precision, "compared": compared, "reference_tensors": len(reference), "rule": rule,
            "bit_exact": bool(exact and compared == len(reference)), "max_abs_diff": max_abs, "max_rel_diff": max_rel,
            "missing": missing, "unknown": unknown, "differ": differ, "passed": not (missing or unknown or differ)}


def weight_problems(result: Mapping[str, Any]) -> list[str]:
    """`compare_weights`' findings, one line each (empty: the package holds exactly the model's weights)."""
    problems = []
    if result["differ"]:
        shown = "; ".join(f"{d['name']}: {d['problem']}" for d in result["differ"][:3])
        problems.append(f"{len(result['differ'])} weight tensor(s) differ from the model's ({shown})")
    if result["missing"]:
        problems.append(f"{len(result['missing'])} of the model's weight tensors are not in the package "
                        f"({', '.join(result['missing'][:3])})")
    if result["unknown"]:
        problems.append(f"the package's conv/linear ops read {len(result['unknown'])} tensor(s) the model does not "
                        f"have ({', '.join(result['unknown'][:3])})")
    return problems
