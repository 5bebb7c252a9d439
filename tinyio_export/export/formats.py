"""FORMATS: every artifact the exporter can write, one row each; the one table that export, verify, deploy, the
report and the docs read (docs/architecture.md: adding a format is one row and one function).

A row says what the file is (suffix, format, runtime, precision, batch), which graph it is made from (`forms`),
which other artifacts it is made from (`needs`), whether verify requires it by default, and which function writes
it. A write function, beside its format's exporter in the format's module, takes the export's shared state
(`context.ExportContext`) and options, writes `ctx.path(name)`, checks it (`ctx.fixed_check`), and returns its manifest
entry's extra fields (`check`, `tolerance`, reports; `_detail` is the progress line). The file names follow the
architecture: tinyio.* for TinyIO, rresnet.* for R-ResNet.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from ..forms import CPU, CPU_CONV1D, CPU_INT8, MOBILE, PLAIN, GraphForm
from .coreml import coreml_version, write_coreml, write_coreml_fp16
from .executorch import executorch_version, write_executorch
from .fp16 import write_fp16
from .int8 import write_int8
from .litert import litert_version, write_litert, write_litert_int8
from .mobile import write_mobile
from .onnx import write_onnx
from .ort import write_ort
from .step import ExportOptions, FormatContext
from .torchscript import write_lite, write_torchscript

WriteFn = Callable[[FormatContext, ExportOptions], dict]


@dataclass(frozen=True)
class Format:
    """One kind of artifact: what it is, what it is made from, and the function that writes it."""

    name: str
    suffix: str  # after the architecture's stem: tinyio.int8.onnx
    format: str  # the file kind in the manifest
    runtime: str  # what runs it (`runners.load_runner`)
    precision: str  # fp32 / fp16 / int8: its bounds (verify_rules)
    batch: int | str  # "dynamic" or a fixed batch
    source: GraphForm  # the graph it is made from
    write: WriteFn
    needs: tuple[str, ...] = ()  # artifacts it is converted from
    required: bool = True  # verify requires it by default (an optional extra's format is not)
    tool: Callable[[], str] | None = None  # the optional package's version; raises ToolMissing when absent
    purpose: str = ""

    def fields(self) -> dict[str, Any]:
        """The fixed fields of its manifest entry (besides the path)."""
        return {"format": self.format, "runtime": self.runtime, "precision": self.precision, "batch": self.batch}


# ---------------------------------------------------------------------------------------------- table
# In export order (a format follows the ones it needs).
FORMATS: dict[str, Format] = {f.name: f for f in (
    Format("onnx", ".onnx", "onnx", "onnxruntime", "fp32", "dynamic", CPU, write_onnx,
           purpose="ONNX Runtime on any CPU"),
    Format("ort", ".ort", "ort", "onnxruntime", "fp32", "dynamic", CPU, write_ort, needs=("onnx",),
           purpose="ONNX Runtime Mobile (a reduced build reads the operator config beside it)"),
    Format("torchscript", ".pt", "torchscript", "torch.jit", "fp32", "dynamic", PLAIN, write_torchscript,
           purpose="PyTorch apps (deprecated upstream)"),
    Format("lite", ".ptl", "ptl", "torch.lite", "fp32", "dynamic", PLAIN, write_lite,
           purpose="PyTorch Mobile's lite interpreter (deprecated upstream)"),
    Format("mobile", ".mobile.onnx", "onnx", "onnxruntime", "fp32", 1, MOBILE, write_mobile,
           purpose="ONNX Runtime's NNAPI (deprecated since Android 15) and Core ML EPs"),
    Format("int8", ".int8.onnx", "onnx", "onnxruntime", "int8", "dynamic", CPU_INT8, write_int8, needs=("onnx",),
           purpose="ONNX Runtime, static QDQ int8"),
    Format("fp16", ".fp16.onnx", "onnx", "onnxruntime", "fp16", "dynamic", CPU_CONV1D, write_fp16, needs=("onnx",),
           purpose="ONNX Runtime on fp16-capable ARM CPUs / GPU EPs"),
    Format("executorch", ".pte", "pte", "executorch", "fp32", 1, MOBILE, write_executorch, required=False,
           tool=executorch_version, purpose="ExecuTorch with the XNNPACK delegate (the `executorch` extra)"),
    # LiteRT from the 2-D form: the 1-D graph converts, but its static int8 file fails to load at DPAA's softmax
    # of the fusion logits (LiteRT's int8 SOFTMAX wants scale 1/256), which the 2-D form precomputes
    Format("litert", ".tflite", "tflite", "litert", "fp32", 1, MOBILE, write_litert, required=False,
           tool=litert_version, purpose="LiteRT (TFLite) with its default XNNPACK delegate (the `litert` extra)"),
    Format("litert-int8", ".int8.tflite", "tflite", "litert", "int8", 1, MOBILE, write_litert_int8,
           needs=("litert",), required=False, tool=litert_version,
           purpose="LiteRT int8: static full-int8 or dynamic-range, whichever passes the int8 criterion and is faster"),
    Format("coreml", ".mlpackage", "mlpackage", "coreml", "fp32", 1, MOBILE, write_coreml, required=False,
           tool=coreml_version, purpose="Core ML, ML Program with float32 compute (the `coreml` extra; predicts on "
                                        "Apple platforms only)"),
    Format("coreml-fp16", ".fp16.mlpackage", "mlpackage", "coreml", "fp16", 1, MOBILE, write_coreml_fp16,
           required=False, tool=coreml_version, purpose="Core ML, ML Program with float16 compute (the `coreml` "
                                                        "extra; the Neural Engine's precision)"),
)}
DEFAULT_REQUIRED = tuple(name for name, f in FORMATS.items() if f.required)

# architecture (ModelConfig.arch) -> the stem of every file exported from it
STEMS: dict[str, str] = {"tinyio": "tinyio", "r-resnet": "rresnet"}
OPERATOR_CONFIG_SUFFIX = ".required_operators.config"  # written beside the .ort (a reduced runtime's op list)


def artifact_stem(arch: str) -> str:
    """The file stem of `arch`'s artifacts ('tinyio', 'rresnet'); ValueError for an architecture without one."""
    try:
        return STEMS[arch]
    except (KeyError, TypeError):
        raise ValueError(f"no artifact names for architecture {arch!r}; expected one of {', '.join(STEMS)}") from None


def artifact_path(name: str, arch: str) -> str:
    """The file name of format `name` exported from an `arch` model, e.g. ('int8', 'r-resnet') -> rresnet.int8.onnx."""
    return artifact_stem(arch) + FORMATS[name].suffix


def operator_config_path(arch: str) -> str:
    """The ORT operator config written beside `arch`'s .ort file, e.g. rresnet.required_operators.config."""
    return artifact_stem(arch) + OPERATOR_CONFIG_SUFFIX


def slot(name: str, arch: str) -> dict[str, Any]:
    """The fixed fields of format `name`'s entry in an `arch` export: path, format, runtime, precision, batch."""
    return {"path": artifact_path(name, arch), **FORMATS[name].fields()}


def arch_named_by(path: str) -> str | None:
    """The architecture whose stem names the file `path` (its first dotted part), or None."""
    first = Path(path).name.split(".", 1)[0]
    return next((arch for arch, stem in STEMS.items() if stem == first), None)


def parse_formats(values: Sequence[str] | str | None) -> list[str]:
    """Format names from a list or comma-separated string ('all' = every format); in export order."""
    if values is None:
        return list(FORMATS)
    items = [values] if isinstance(values, str) else list(values)
    names = {v.strip().lower() for item in items for v in str(item).split(",") if v.strip()}
    if "all" in names:
        return list(FORMATS)
    unknown = sorted(names - set(FORMATS))
    if unknown:
        raise ValueError(f"unknown format(s) {', '.join(unknown)}; choose from {', '.join(FORMATS)} or all")
    return [f for f in FORMATS if f in names]
