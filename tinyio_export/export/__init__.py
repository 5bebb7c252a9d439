"""Export a checkpoint to every phone format, check each file against the training-form model, write a manifest.

    from tinyio_export.export import export_artifacts
    manifest = export_artifacts("models/tinyio/tinyio_demo.pt", "out/")

The package, by concern: `formats` (FORMATS, the table of every format, and the file names), `artifacts` (the
export job), `context` (its shared state and the loop over FORMATS), one module per format family (`onnx`, `ort`,
`torchscript`, `mobile`, `int8`, `fp16`, `executorch`: the exporter and the format's write function), `cpu_form`
(the CPU graph forms), `manifest` (manifest.json and the reference inputs), `runners` (each file in its runtime).
"""
from __future__ import annotations

from ..util.runners import load_runner
from .artifacts import estimate_export_bytes, exit_code, export_artifacts, export_inputs
from .errors import CheckFailed, ExportInputError
from .formats import FORMATS, artifact_path

__all__ = ["export_artifacts", "exit_code", "estimate_export_bytes", "ExportInputError", "CheckFailed", "FORMATS",
           "artifact_path", "load_runner", "export_inputs"]
