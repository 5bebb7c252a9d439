"""One export's shared state and the loop over FORMATS: the staging folder, the loaded checkpoint and its deploy
model, the reference inputs, the manifest being built; each format's write function gets this `ExportContext`."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import console
from ..data.check_windows import WINDOW_STEP, NoUsableWindows, edge_case_windows, select_windows
from ..onnx_file import build_metadata
from ..quantize import calibration_windows
from ..util.errors import ToolMissing, first_line
from ..util.files import remove_artifact
from ..util.runners import load_runner
from ..util.runs import run_torch
from ..verify_rules import FIXED
from ..writes import is_write_error
from . import fresh
from .errors import CheckFailed, ExportInputError
from .formats import FORMATS, artifact_path, operator_config_path, slot
from .inputs import heldout_folder, load_sequences_for
from .manifest import artifact_entry, max_diffs
from .step import ExportOptions
from .torchscript import trace


@dataclass
class ExportContext:
    """The state every format's write function shares: the one implementation of `step.FormatContext`."""

    staging: Path
    work: Path
    deploy: Any  # the deploy-form model (eval)
    ckpt: Any  # the loaded Checkpoint: its model (train or deploy form) is the reference
    ref_x: np.ndarray
    ref_y: np.ndarray
    manifest: dict
    progress: bool
    explicit: bool  # the formats were asked for by name (a missing tool is then exit 2)
    meta: dict[str, dict[str, str]] = field(init=False)
    base_errors: dict[str, str] = field(default_factory=dict)  # artifact -> why the formats made from it cannot be
    _trace: tuple[Any, list[str]] | None = None

    def __post_init__(self) -> None:
        self.meta = {p: build_metadata(self.deploy.config, self.ckpt.sha256, p) for p in ("fp32", "fp16", "int8")}

    @property
    def arch(self) -> str:
        return self.deploy.config.arch

    # ------------------------------------------------------------------------------------ helpers
    def path(self, name: str) -> Path:
        """Where format `name` is staged: its file name follows the architecture (`formats.artifact_path`)."""
        return self.staging / artifact_path(name, self.arch)

    def operator_config_path(self) -> Path:
        """Where the .ort's required-operators config is staged."""
        return self.staging / operator_config_path(self.arch)

    def slot(self, name: str) -> dict[str, Any]:
        """The fixed fields of format `name`'s manifest entry in this export (`formats.slot`)."""
        return slot(name, self.arch)

    def source(self, name: str) -> Any:
        """The graph form format `name` is made from."""
        return FORMATS[name].source

    def say(self, message: str) -> None:
        """A progress line under the current format's step."""
        if self.progress:
            console.info(f"    {message}")

    def keep(self, key: str, path: Path) -> None:
        """Keep a private copy of `path` (an artifact, or a graph one is made from) for verify (`export.fresh`)."""
        fresh.remember(fresh.checkpoint_key(self.ckpt), key, path)

    def built(self, name: str) -> Path:
        """The staged file of artifact `name` that another format is made from; raises when its export failed."""
        if name in self.base_errors:
            raise RuntimeError(self.base_errors[name])
        return self.path(name)

    def traced(self) -> tuple[Any, list[str]]:
        """The deploy model traced once (TorchScript and lite share it), with the tracer's warnings."""
        if self._trace is None:
            import torch

            self._trace = trace(self.deploy, torch.from_numpy(self.ref_x[:2]))
        return self._trace

    def reference(self, x: np.ndarray) -> np.ndarray:
        """The source checkpoint's model on `x` (what verify compares every artifact against)."""
        return run_torch(self.ckpt.model, x, batch=256, out_dim=self.deploy.config.out_dim)

    def check(self, name: str) -> dict:
        """Max abs / rel diff of the staged file `name` (in its runtime) on the reference inputs."""
        run = load_runner({"name": name, **self.slot(name)}, self.staging)
        return max_diffs(run(self.ref_x), self.ref_y)

    def fixed_check(self, name: str) -> tuple[dict, dict]:
        """`check` judged by the precision's fixed bound (verify_rules.FIXED); CheckFailed when over it."""
        precision = FORMATS[name].precision
        tolerance = {"max_abs": FIXED[precision]["max_abs"]}
        check = self.check(name)
        check["passed"] = check["max_abs_diff"] <= tolerance["max_abs"]
        if not check["passed"]:
            raise CheckFailed(f"{name}: max abs diff {check['max_abs_diff']:.3g} against the {self.ckpt.form}-form "
                              f"model exceeds the {precision} tolerance {tolerance['max_abs']:g}", export_check=check)
        return check, tolerance

    def search_windows(self, opts: ExportOptions) -> tuple[np.ndarray, np.ndarray]:
        """Windows a precision search is judged on: the reference inputs, the calibration windows and the
        windows verify picks from the held-out data by default; and verify's edge-case windows."""

        config = self.deploy.config
        calib = opts.calib_windows
        parts = [self.ref_x] + ([calib] if calib is not None and len(calib) else [])
        try:
            held_seqs = load_sequences_for(heldout_folder(opts.heldout_dir), "held-out")
            # evenly spread over all the held-out data, and the exact windows verify picks by default
            parts.append(calibration_windows(held_seqs, config.window, WINDOW_STEP, 512))
            parts.append(select_windows(held_seqs, config.window, 256, 0)[0])
        except (NoUsableWindows, ExportInputError):  # no usable held-out sequence: the rest still counts
            pass
        return np.concatenate(parts).astype(np.float32), edge_case_windows(config.window, config.in_channels)[1]

    # ------------------------------------------------------------------------------------ the loop
    def run(self, wanted: list[str], opts: ExportOptions) -> list[str]:
        """Write every format in `wanted`, and the artifacts they are made from, in FORMATS order; returns those
        written only as a base (not listed in the manifest: the caller removes their files)."""
        needed = {base for name in wanted for base in FORMATS[name].needs}
        bases = [name for name in FORMATS if name in needed and name not in wanted]
        for name in FORMATS:
            if name not in wanted and name not in bases:
                continue
            if name in wanted and not self._tool_available(name):
                continue
            self._attempt(name, opts)
            failure = next((f for f in self.manifest["failed"] if f["name"] == name), None)
            if failure is not None and name in needed:
                self.base_errors[name] = f"needs {self.path(name).name}, whose export failed ({failure['error']})"
            if name in bases:  # reported under the formats that needed it, not as an artifact of its own
                self.manifest["failed"] = [f for f in self.manifest["failed"] if f["name"] != name]
                self.manifest["artifacts"] = [a for a in self.manifest["artifacts"] if a["name"] != name]
        return bases

    def _tool_available(self, name: str) -> bool:
        tool = FORMATS[name].tool
        if tool is None:
            return True
        try:
            tool()
            return True
        except ToolMissing as exc:
            self.manifest["skipped"].append({"name": name, "reason": str(exc), "requested_explicitly": self.explicit})
            if self.progress:
                console.info(f"– {name} skipped: {exc}")
            return False

    def _versions(self, runtime: str) -> str:
        import onnxruntime
        import torch

        return {"onnxruntime": onnxruntime.__version__, "torch.jit": str(torch.__version__),
                "torch.lite": str(torch.__version__)}.get(runtime, "unknown")

    def _entry(self, name: str, check: dict, tolerance: dict, seconds: float, **extra: Any) -> dict:
        opset = extra.pop("opset", None)
        version = extra.pop("runtime_version", None) or self._versions(FORMATS[name].runtime)
        return artifact_entry(name, self.staging, fixed=self.slot(name), runtime_version=version, tolerance=tolerance,
                              check=check, opset=opset, export_seconds=round(seconds, 2), **extra)

    def _attempt(self, name: str, opts: ExportOptions) -> None:
        """Run one format's write function; record its entry, or the failure/skip, never raising (but Ctrl-C)."""
        try:
            with console.step(name, quiet=not self.progress) as note:
                result = FORMATS[name].write(self, opts)
                note["detail"] = result.pop("_detail", None)
            self.manifest["artifacts"].append(self._entry(name, seconds=note["seconds"], **result))
            self.keep(name, self.path(name))  # what this checkpoint exports to, for a verify in this process
        except ToolMissing as exc:
            self.manifest["skipped"].append({"name": name, "reason": str(exc), "requested_explicitly": self.explicit})
            if self.progress:
                console.info(f"  skipped {name}: {exc}")
        except Exception as exc:  # CheckFailed, ExportInputError, or the exporter's own error
            if is_write_error(exc):  # a full or read-only disk fails every later format too: stop the export
                raise
            kind = (
                "check" if isinstance(exc, CheckFailed) else "input" if isinstance(exc, ExportInputError) else "error"
            )
            entry = {"name": name, "error": str(exc) if kind != "error" else first_line(exc, limit=400), "kind": kind}
            entry.update(getattr(exc, "details", {}))
            self.manifest["failed"].append(entry)
            remove_artifact(self.path(name))  # a file, or a package directory
            if self.progress:
                console.info(f"  {name} failed: {entry['error']}")
