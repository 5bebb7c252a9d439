"""ORT format (`.ort`) for ONNX Runtime Mobile, via onnxruntime.tools.convert_onnx_models_to_ort.

Converted with the 'Fixed' optimization style (all graph optimizations applied before saving: the
right style for the CPU EP; the NNAPI/CoreML EPs use the separate `tinyio.mobile.onnx`) and
target platform 'arm' (phones: skips the x86-only NCHWc layout). The required-operators config the
tool writes is kept beside the model for a reduced (minimal) ONNX Runtime build
(`build.sh --minimal_build --include_ops_by_config tinyio.required_operators.config`).
"""
from __future__ import annotations

import contextlib
import io
import logging
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import onnxruntime

from ..onnx_file import OPSET
from .step import ExportOptions, FormatContext


def export_ort(onnx_path: Path, ort_path: Path, config_path: Path, *, target_platform: str = "arm") -> dict[str, Any]:
    """Convert `onnx_path`; move the .ort and its required-operators config to their final names."""
    from onnxruntime.tools.convert_onnx_models_to_ort import OptimizationStyle, convert_onnx_models_to_ort

    with tempfile.TemporaryDirectory(prefix=".ort-", dir=ort_path.parent) as tmp:
        src = Path(tmp) / "src" / (ort_path.stem + ".onnx")
        src.parent.mkdir()
        shutil.copyfile(onnx_path, src)
        out_dir = Path(tmp) / "out"
        log = io.StringIO()
        tool_logger = logging.getLogger("ort_format_model.utils")  # logs an INFO line per config it writes
        level = tool_logger.level
        tool_logger.setLevel(logging.WARNING)
        try:
            with contextlib.redirect_stdout(log):
                convert_onnx_models_to_ort(src, output_dir=out_dir, optimization_styles=[OptimizationStyle.Fixed],
                                           target_platform=target_platform)
        finally:
            tool_logger.setLevel(level)
        produced = out_dir / (ort_path.stem + ".ort")
        config = out_dir / (ort_path.stem + ".required_operators.config")
        if not produced.is_file() or not config.is_file():
            raise RuntimeError(f"convert_onnx_models_to_ort wrote no model/config ({log.getvalue().strip()[-300:]})")
        # The tool writes absolute temporary paths into the config's comment lines: name the file instead.
        lines = [f"# - {ort_path.name}" if line.startswith("# - ") else line
                 for line in config.read_text().splitlines()]
        config.write_text("\n".join(lines) + "\n")
        os.replace(config, config_path)
        os.replace(produced, ort_path)
    operators = [line for line in config_path.read_text().splitlines() if line and not line.startswith("#")]
    return {
        "converter": f"onnxruntime.tools.convert_onnx_models_to_ort (onnxruntime {onnxruntime.__version__})",
        "optimization_style": "Fixed", "target_platform": target_platform,
        "required_operators_config": config_path.name, "required_operators": operators,
    }


OPERATOR_CONFIG_KEY = "operator_config"  # `export.fresh`: the config the converter wrote beside the .ort


def write_ort(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `ort` format, converted from the onnx file, with its operator config beside it."""
    src = ctx.built("onnx")
    config = ctx.operator_config_path()
    report = export_ort(src, ctx.path("ort"), config)
    ctx.keep(OPERATOR_CONFIG_KEY, config)  # what verify compares the folder's operator config with
    check, tol = ctx.fixed_check("ort")
    return {"check": check, "tolerance": tol, "opset": OPSET, "required_operators_config": config.name,
            "ort_conversion": report, "_detail": f"max diff {check['max_abs_diff']:.2g}"}
