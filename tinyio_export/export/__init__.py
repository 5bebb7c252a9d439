"""Export a checkpoint to every phone format, check each file against the training-form model, write a manifest.

    from tinyio_export.export import export_artifacts
    manifest = export_artifacts("models/tinyio/tinyio_demo.pt", "out/")

Always from the deploy (fused, BatchNorm-free) model. Formats (docs/export.md): onnx, ort, torchscript,
lite, mobile, int8, fp16, executorch. Everything is written into a hidden staging folder beside
`out_dir` (each file under a temporary name, renamed when complete) that replaces `out_dir` only at
the end, so an interrupted export leaves nothing that looks finished and an existing folder is never
half-overwritten. A format that fails is listed in `failed` (its file is not kept), one whose tool is
missing in `skipped`; the others are still written. `exit_code(manifest)` maps that to 0 / 1 / 2.

Heavy imports (onnx, onnxruntime) happen inside the functions: importing this package is cheap.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any, Callable, Sequence

from ..writes import check_free_space, guarded_output, is_write_error
from .manifest import (ARTIFACTS, FORMATS, INT8_ATE_CHANGE_PCT, INT8_TOLERANCE_FACTOR, TOLERANCE, artifact_path,
                       operator_config_path, parse_formats, slot)

__all__ = ["export_artifacts", "exit_code", "ExportInputError", "FORMATS", "ARTIFACTS", "artifact_path", "load_runner"]


# int8's median / p90 bounds: this x the file's own figures at export. Quantiles of a few hundred windows move
# with the choice of windows (the demo's p90: 0.0327 m/s on the export's 1024 windows, 0.0385 on verify's 256);
# 2 leaves room for that and stays below the 1.08 swap's 3.3x / 2.4x of the int8 figures (docs/ci.md).
INT8_SPREAD_FACTOR = 2.0


def _bound(measured: float, factor: float = INT8_TOLERANCE_FACTOR) -> float:
    """An int8 tolerance from a measured error: `factor` times it, 3 significant digits."""
    return float(f"{max(factor * measured, 1e-6):.3g}")


class ExportInputError(ValueError):
    """Unusable input for an export (calibration or held-out data): exit code 2."""


class CheckFailed(RuntimeError):
    """An artifact failed its numeric check (or int8 its ATE criterion): exit code 1."""

    def __init__(self, message: str, **details: Any) -> None:
        super().__init__(message)
        self.details = details


def load_runner(artifact_entry: dict, directory: str | os.PathLike) -> Callable:
    """See tinyio_export.export.runners.load_runner."""
    from .runners import load_runner as _load

    return _load(artifact_entry, directory)


def exit_code(manifest: dict) -> int:
    """0 all requested formats written; 2 unusable input or a missing tool for an explicitly requested format;
    1 any other failure (a failed numeric check or ATE criterion, an exporter error)."""
    if any(f.get("kind") in ("input", "tool") for f in manifest.get("failed", [])) or any(
            s.get("requested_explicitly") for s in manifest.get("skipped", [])):
        return 2
    return 1 if manifest.get("failed") else 0


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:400]}" if text else type(exc).__name__


def _load_sequences(folder: Path, what: str) -> list:
    from tinyio_runtime.ronin import SequenceFormatError, load_sequences

    try:
        return load_sequences(folder)
    except (FileNotFoundError, SequenceFormatError, ImportError) as exc:
        raise ExportInputError(f"{what} data {folder}: {exc}") from None


def _bundled(split: str) -> Path | None:
    try:
        from ..data.bundled import bundled_sequences_dir
    except ImportError:
        return None
    return bundled_sequences_dir(split)


def _prepare_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out} is not empty; pass --force (force=True) to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)


# Peak staging of one export, in bytes per deploy-model parameter (fp32 files, int8 candidates, work files):
# measured 146 MB for the demo checkpoint's 2.97 M deploy parameters (49 B/param); 64 leaves a margin.
STAGING_BYTES_PER_PARAM = 64
STAGING_BYTES_FIXED = 32 * 2 ** 20  # reference inputs, manifest, small models' fixed overheads


def estimate_export_bytes(model: Any) -> int:
    """Free space an export of `model` needs at its peak (the staging folder before the swap)."""
    params = sum(p.numel() for p in model.parameters())
    return int(STAGING_BYTES_PER_PARAM * params + STAGING_BYTES_FIXED)


def _swap_in(staging: Path, out: Path) -> None:
    """Put the finished staging folder at `out`; an existing `out` is moved aside first and removed after."""
    if out.is_dir() and not any(out.iterdir()):
        out.rmdir()
    if out.exists():
        old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
        os.replace(out, old)
        os.replace(staging, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(staging, out)


def export_artifacts(checkpoint: Any, out_dir: str | os.PathLike, formats: Sequence[str] | str | None = None,
                     calib_dir: str | os.PathLike | None = None, force: bool = False,
                     ate_fn: Callable[[Path], float] | None = None, progress: bool = True, *,
                     heldout_dir: str | os.PathLike | None = None, latency_runs: int = 300,
                     max_calib_windows: int = 512, reference_count: int = 64,
                     max_excluded: int | None = 64) -> dict:
    """Export `checkpoint` (a path, or a loaded Checkpoint) into `out_dir`; returns the manifest (also written).

    formats: names or a comma list (default: all). calib_dir: RoNIN-layout sequences for int8 calibration
    and the data part of the reference inputs (default: the bundled synthetic `calib` split).
    ate_fn(onnx_path) -> ATE: int8's acceptance criterion (default: mean ATE over `heldout_dir`, by
    default the bundled `heldout` split). Raises CheckpointError / FileExistsError / ExportInputError
    for unusable input before anything is written.
    """
    from ..checkpoint import Checkpoint, load_checkpoint

    explicit = formats is not None
    try:
        wanted = parse_formats(formats)
    except ValueError as exc:
        raise ExportInputError(str(exc)) from None
    out = Path(out_dir)
    with guarded_output(out, directory=True):  # symlink, mount point, read-only, a live export; stale staging
        _prepare_out(out, force)
        ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
        return _export_locked(ckpt, out, wanted, explicit, calib_dir=calib_dir, ate_fn=ate_fn, progress=progress,
                              heldout_dir=heldout_dir, latency_runs=latency_runs, max_calib_windows=max_calib_windows,
                              reference_count=reference_count, max_excluded=max_excluded)


def _export_locked(ckpt: Any, out: Path, wanted: list[str], explicit: bool, *, calib_dir: Any, ate_fn: Any,
                   progress: bool, heldout_dir: Any, latency_runs: int, max_calib_windows: int, reference_count: int,
                   max_excluded: int | None) -> dict:
    import numpy as np
    import torch

    from ..nets import config_to_dict
    from ..reparam import reparameterize
    from . import manifest as mf

    reference_model = ckpt.model.eval()
    deploy = reference_model if ckpt.form == "deploy" else reparameterize(reference_model)
    config = deploy.config

    # data: calibration (int8 + reference inputs), held-out (int8's default ATE criterion)
    calib_path = Path(calib_dir) if calib_dir is not None else None
    calib_seqs: list = []
    if calib_path is not None:
        calib_seqs = _load_sequences(calib_path, "calibration")
    elif "int8" in wanted:
        bundled = _bundled("calib")
        if bundled is not None:
            calib_path, calib_seqs = bundled, _load_sequences(bundled, "bundled calibration")
    calib_windows = None
    if calib_seqs:
        from ..quantize import calibration_windows

        calib_windows = calibration_windows(calib_seqs, config.window, 10, max_calib_windows)

    check_free_space(out, estimate_export_bytes(deploy))
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    work = staging / ".work"
    work.mkdir()
    try:
        ref_x, ref_info = mf.reference_inputs(config.window, count=reference_count, data_windows=calib_windows,
                                              channels=config.in_channels)
        with torch.no_grad():
            ref_y = reference_model(torch.from_numpy(ref_x)).numpy().astype(np.float32)
        mf.save_reference(staging / mf.REFERENCE_NAME, ref_x, ref_y)
        ref_info.update(file=mf.REFERENCE_NAME, outputs="velocity of the source checkpoint's model "
                        f"({ckpt.form} form, eval, float32), stored beside the inputs",
                        calibration_data=str(calib_path) if calib_path else None)
        source = {"path": str(ckpt.path) if ckpt.path else None, "sha256": ckpt.sha256, "form": ckpt.form,
                  "arch": config.arch, "config": config_to_dict(config)}
        manifest = mf.new_manifest(source, ref_info)
        runner = _Exporter(staging, work, deploy, ckpt, ref_x, ref_y, manifest, progress, explicit)
        runner.run(wanted, calib_windows=calib_windows, calib_path=calib_path, ate_fn=ate_fn,
                   heldout_dir=heldout_dir, latency_runs=latency_runs, max_excluded=max_excluded)
        shutil.rmtree(work, ignore_errors=True)
        if "onnx" not in wanted:
            (staging / artifact_path("onnx", config.arch)).unlink(missing_ok=True)
        manifest["files"] = mf.folder_files(staging, manifest)
        mf.write_manifest(staging, manifest)
        _swap_in(staging, out)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return manifest


class _Exporter:
    """The per-format steps of one export, sharing the staging folder, the models and the reference set."""

    def __init__(self, staging: Path, work: Path, deploy: Any, ckpt: Any, ref_x: Any, ref_y: Any,
                 manifest: dict, progress: bool, explicit: bool) -> None:
        from .onnx import build_metadata

        self.staging, self.work, self.deploy, self.ckpt = staging, work, deploy, ckpt
        self.ref_x, self.ref_y, self.manifest = ref_x, ref_y, manifest
        self.progress, self.explicit = progress, explicit
        self.arch = deploy.config.arch
        self.meta = {p: build_metadata(deploy.config, ckpt.sha256, p) for p in ("fp32", "fp16", "int8")}
        self.base_onnx_error: str | None = None
        self.traced = None

    # ------------------------------------------------------------------------------------ helpers
    def _path(self, name: str) -> Path:
        """Where format `name` is staged: its file name follows the architecture (manifest.artifact_path)."""
        return self.staging / artifact_path(name, self.arch)

    def _say(self, message: str) -> None:
        if self.progress:
            from ..console import info

            info(f"    {message}")

    def _check(self, name: str) -> dict:
        from .manifest import max_diffs
        from .runners import load_runner

        run = load_runner({"name": name, **slot(name, self.arch)}, self.staging)
        return max_diffs(run(self.ref_x), self.ref_y)

    def _fixed_check(self, name: str) -> tuple[dict, dict]:
        precision = ARTIFACTS[name]["precision"]
        tolerance = TOLERANCE[precision]
        check = self._check(name)
        check["passed"] = check["max_abs_diff"] <= tolerance["max_abs"]
        if not check["passed"]:
            raise CheckFailed(f"{name}: max abs diff {check['max_abs_diff']:.3g} against the {self.ckpt.form}-form "
                              f"model exceeds the {precision} tolerance {tolerance['max_abs']:g}", export_check=check)
        return check, tolerance

    def _versions(self, runtime: str) -> str:
        import onnxruntime
        import torch

        return {"onnxruntime": onnxruntime.__version__, "torch.jit": str(torch.__version__),
                "torch.lite": str(torch.__version__)}.get(runtime, "unknown")

    def _entry(self, name: str, check: dict, tolerance: dict, seconds: float, **extra: Any) -> dict:
        from .manifest import artifact_entry

        opset = extra.pop("opset", None)
        version = extra.pop("runtime_version", None) or self._versions(ARTIFACTS[name]["runtime"])
        return artifact_entry(name, self.staging, arch=self.arch, runtime_version=version, tolerance=tolerance,
                              check=check, opset=opset, export_seconds=round(seconds, 2), **extra)

    def _attempt(self, name: str, fn: Callable[[], dict]) -> None:
        """Run one format's step; record its entry, or the failure/skip, never raising (but Ctrl-C)."""
        from .. import console
        from .executorch import ToolMissing

        try:
            with console.step(name, quiet=not self.progress) as note:
                result = fn()
                note["detail"] = result.pop("_detail", None)
            self.manifest["artifacts"].append(self._entry(name, seconds=note["seconds"], **result))
        except ToolMissing as exc:
            self.manifest["skipped"].append({"name": name, "reason": str(exc), "requested_explicitly": self.explicit})
            if self.progress:
                console.info(f"  skipped {name}: {exc}")
        except (CheckFailed, ExportInputError, Exception) as exc:
            if is_write_error(exc):  # a full or read-only disk fails every later format too: stop the export
                raise
            kind = "check" if isinstance(exc, CheckFailed) else "input" if isinstance(exc, ExportInputError) else "error"
            entry = {"name": name, "error": str(exc) if kind != "error" else _first_line(exc), "kind": kind}
            entry.update(getattr(exc, "details", {}))
            self.manifest["failed"].append(entry)
            self._path(name).unlink(missing_ok=True)
            if self.progress:
                console.info(f"  {name} failed: {entry['error']}")

    # ------------------------------------------------------------------------------------ formats
    def run(self, wanted: list[str], **options: Any) -> None:
        needs_onnx = [f for f in wanted if f in ("onnx", "ort", "int8", "fp16")]
        if needs_onnx:
            self._attempt("onnx", self._onnx)
            if not any(a["name"] == "onnx" for a in self.manifest["artifacts"]):
                cause = next((f["error"] for f in self.manifest["failed"] if f["name"] == "onnx"), "")
                self.base_onnx_error = f"needs {self._path('onnx').name}, whose export failed ({cause})"
                if "onnx" not in wanted:  # report the base failure under the formats that needed it
                    self.manifest["failed"] = [f for f in self.manifest["failed"] if f["name"] != "onnx"]
            elif "onnx" not in wanted:
                self.manifest["artifacts"] = [a for a in self.manifest["artifacts"] if a["name"] != "onnx"]
        steps = {"ort": self._ort, "torchscript": self._torchscript, "lite": self._lite, "mobile": self._mobile,
                 "int8": lambda: self._int8(**options), "fp16": lambda: self._fp16(**options), "executorch": self._executorch}
        for name in wanted:
            if name == "executorch" and not self._executorch_available():
                continue
            if name != "onnx":
                self._attempt(name, steps[name])

    def _executorch_available(self) -> bool:
        from .. import console
        from .executorch import ToolMissing, executorch_version

        try:
            executorch_version()
            return True
        except ToolMissing as exc:
            self.manifest["skipped"].append({"name": "executorch", "reason": str(exc),
                                             "requested_explicitly": self.explicit})
            if self.progress:
                console.info(f"– executorch skipped: {exc}")
            return False

    def _needs_onnx(self) -> Path:
        if self.base_onnx_error:
            raise RuntimeError(self.base_onnx_error)
        return self._path("onnx")

    def _onnx(self) -> dict:
        from .onnx import export_onnx

        report = export_onnx(self.deploy, self._path("onnx"), self.meta["fp32"],
                             self.ref_x[:8], self.work)
        check, tol = self._fixed_check("onnx")
        opset = report.pop("opset")
        return {"check": check, "tolerance": tol, "opset": opset, "onnx_export": report,
                "_detail": f"opset {opset}, {report['nodes']} nodes, max diff {check['max_abs_diff']:.2g}"}

    def _ort(self) -> dict:
        from .onnx import OPSET
        from .ort import export_ort

        src = self._needs_onnx()
        config = self.staging / operator_config_path(self.arch)
        report = export_ort(src, self._path("ort"), config)
        check, tol = self._fixed_check("ort")
        return {"check": check, "tolerance": tol, "opset": OPSET, "required_operators_config": config.name,
                "ort_conversion": report, "_detail": f"max diff {check['max_abs_diff']:.2g}"}

    def _trace(self) -> Any:
        import torch

        from .torchscript import trace

        if self.traced is None:
            self.traced, self.trace_warnings = trace(self.deploy, torch.from_numpy(self.ref_x[:2]))
        return self.traced

    def _torchscript(self) -> dict:
        from .torchscript import save_torchscript

        report = save_torchscript(self._trace(), self._path("torchscript"), self.meta["fp32"])
        report["warnings"] = self.trace_warnings + report["warnings"]
        check, tol = self._fixed_check("torchscript")
        return {"check": check, "tolerance": tol, "deprecated": "torch.jit (TorchScript) is deprecated upstream",
                "torchscript_export": report, "_detail": f"max diff {check['max_abs_diff']:.2g}"}

    def _lite(self) -> dict:
        from .torchscript import export_lite

        report = export_lite(self._trace(), self._path("lite"), self.meta["fp32"])
        check, tol = self._fixed_check("lite")
        return {"check": check, "tolerance": tol, "deprecated": "the lite interpreter is deprecated upstream (ExecuTorch replaces it)",
                "lite_export": report, "_detail": f"max diff {check['max_abs_diff']:.2g}"}

    def _mobile(self) -> dict:
        from .mobile import export_mobile

        report = export_mobile(self.deploy, self._path("mobile"), self.meta["fp32"],
                               self.ref_x[:8], self.work)
        check, tol = self._fixed_check("mobile")
        usability = report.pop("mobile_usability")
        verdicts = {ep: usability[ep]["verdict"] for ep in ("nnapi", "coreml_mlprogram", "coreml_neuralnetwork")}
        return {"check": check, "tolerance": tol, "opset": report.pop("opset"), "mobile_usability": usability,
                "mobile_export": report, "_detail": ", ".join(f"{k} {v}" for k, v in verdicts.items())}

    def _int8(self, *, calib_windows: Any, calib_path: Path | None, ate_fn: Any, heldout_dir: Any,
              latency_runs: int, max_excluded: int | None) -> dict:
        from ..quantize import default_ate_fn, quantize_int8

        src = self._needs_onnx()
        if calib_windows is None or len(calib_windows) == 0:
            raise ExportInputError("no calibration data: pass --calib DATA (a folder of RoNIN-layout sequences)")
        from ..quantize import calibration_windows

        basis = [calib_windows]
        held = Path(heldout_dir) if heldout_dir is not None else _bundled("heldout")
        held_seqs = _load_sequences(held, "held-out") if held is not None else None
        if ate_fn is None:
            if held_seqs is None:
                raise ExportInputError("no held-out sequences for the int8 ATE criterion: pass --heldout DATA")
            ate_fn = default_ate_fn(held_seqs, self.deploy.config.window, 10)
        if held_seqs:  # the bound must cover the data verify will check, whoever judges the ATE
            basis.append(calibration_windows(held_seqs, self.deploy.config.window, 10, 512))
        # quantized from the CPU form made for it (export.cpu_form): DPAA in 2-D, one stem conv per sensor
        from .onnx import export_onnx

        source = self.work / "int8_source.onnx"
        source_report = export_onnx(self.deploy, source, self.meta["fp32"], self.ref_x[:8], self.work,
                                    graph_form="cpu-int8")
        report = quantize_int8(source, self._path("int8"), calib_windows, ate_fn=ate_fn,
                               workdir=self.work / "int8", metadata=self.meta["int8"], latency_runs=latency_runs,
                               max_excluded=max_excluded, tolerance_pct=INT8_ATE_CHANGE_PCT, reference_path=src,
                               log=self._say)
        report["source_graph_form"] = source_report["graph_form"]
        report["calibration_data"] = str(calib_path) if calib_path else None
        if not report["criterion"]["met"]:
            raise CheckFailed(f"int8: ATE {report['int8_ate']:.4f} m is {report['ate_change_pct']:+.2f} % from the "
                              f"float model's {report['float_ate']:.4f} m (limit +{INT8_ATE_CHANGE_PCT:g} %) even with "
                              f"{len(report['excluded_nodes'])} node(s) kept in float", quantization=report)
        check = self._check("int8")
        # The bound covers more than the reference set: every calibration (and held-out) window too, so a
        # later check on other real windows measures a regression, not the quantization error itself.
        import numpy as np

        from ..verify_rules import int8_error_figures
        from .manifest import max_diffs
        from .runners import load_runner

        x = np.concatenate(basis)
        want = self._reference(x)
        run = load_runner({"name": "int8", **slot("int8", self.arch)}, self.staging)
        y = run(x)
        wide = max_diffs(y, want)
        measured = max(check["max_abs_diff"], wide["max_abs_diff"])
        # the file's own per-window error distribution (what verify judges, verify_rules), on these windows and
        # on the windows verify picks from the held-out data by default; the larger of each figure
        spread = int8_error_figures(y, want)
        from ..verify import VerifyInputError, select_windows

        try:
            xv = select_windows(held_seqs, self.deploy.config.window, 256, 0)[0] if held_seqs else None
        except VerifyInputError:  # no held-out sequence longer than a window
            xv = None
        if xv is not None:
            want_v = self._reference(xv)
            spread = {k: max(v, int8_error_figures(run(xv), want_v)[k]) for k, v in spread.items()}
        check.update(passed=True, ate_change_pct=report["ate_change_pct"], data_windows=int(len(x)),
                     data_max_abs_diff=wide["max_abs_diff"], data_max_rel_diff=wide["max_rel_diff"],
                     data_error=spread)
        tolerance = {"max_abs": _bound(measured), "p50_abs": _bound(spread["p50_abs"], INT8_SPREAD_FACTOR),
                     "p90_abs": _bound(spread["p90_abs"], INT8_SPREAD_FACTOR), "ate_change_pct": INT8_ATE_CHANGE_PCT,
                     "rule": (f"max_abs = {INT8_TOLERANCE_FACTOR} x the largest max abs diff measured on this file "
                              f"(reference inputs and {len(x)} calibration/held-out windows); p50_abs / p90_abs = "
                              f"{INT8_SPREAD_FACTOR} x the larger median / 90th percentile per-window error on those "
                              "windows and on verify's default held-out windows; verify applies each only where "
                              "tighter than the project's rules")}
        return {"check": check, "tolerance": tolerance, "opset": report.pop("opset", None), "quantization": report,
                "_detail": f"{report['activation_type']} {report['calibration_method']}, "
                           f"ATE {report['ate_change_pct']:+.2f} %, {len(report['excluded_nodes'])} in float"}

    def _fp16(self, *, calib_windows: Any, heldout_dir: Any, **_unused: Any) -> dict:
        from ..quantize import FP16_SEARCH_MARGIN, search_fp16
        from ..verify_rules import FIXED
        from .onnx import OPSET, export_onnx

        self._needs_onnx()  # the base export's failure is reported under fp16 too
        # from the 1-D conv form: ONNX Runtime's fp16 2-D conv kernels round differently (cpu_form.to_cpu_form)
        source = self.work / "fp16_source.onnx"
        source_report = export_onnx(self.deploy, source, self.meta["fp32"], self.ref_x[:8], self.work,
                                    graph_form="cpu-conv1d")
        windows, edge = self._search_windows(calib_windows, heldout_dir)
        report = search_fp16(source, self._path("fp16"), self.meta["fp16"], windows=windows,
                             reference=self._reference(windows), edge_windows=edge,
                             edge_reference=self._reference(edge), tolerance=FIXED["fp16"]["max_abs"], log=self._say)
        report["source_graph_form"] = source_report["graph_form"]
        tolerance = FIXED["fp16"]["max_abs"]
        where = f"on {len(windows)} reference, calibration and held-out windows"
        if not report["within_bound"]:
            raise CheckFailed(f"fp16: max |dv| {report['max_abs']:.3g} m/s (edge cases {report['edge_max_scaled']:.3g} "
                              f"scaled) {where} exceeds {tolerance:g} even with the first "
                              f"{len(report['float32_layers'])} layer(s) in float32", fp16_conversion=report)
        check, tol = self._fixed_check("fp16")
        kept = report["float32_layers"]
        detail = f"max diff {check['max_abs_diff']:.2g}" + (f", {len(kept)} layer(s) in float32" if kept else "")
        if not report["met"]:
            report["warning"] = (f"max |dv| {report['max_abs']:.3g} m/s {where}: within the {tolerance:g} bound but "
                                 f"not its {FP16_SEARCH_MARGIN:g} x margin; other data may exceed it")
            self._say(f"warning: {report['warning']}")
            detail += " (within the bound, not the margin)"
        return {"check": check, "tolerance": tol, "opset": report.pop("opset", OPSET), "fp16_conversion": report,
                "_detail": detail}

    def _search_windows(self, calib_windows: Any, heldout_dir: Any) -> tuple[Any, Any]:
        """Windows a precision search is judged on: the reference inputs, the calibration windows and the
        windows verify picks from the held-out data by default; and verify's edge-case windows."""
        import numpy as np

        from ..quantize import calibration_windows
        from ..verify import VerifyInputError, edge_case_windows, select_windows

        config = self.deploy.config
        parts = [self.ref_x] + ([calib_windows] if calib_windows is not None and len(calib_windows) else [])
        held = Path(heldout_dir) if heldout_dir is not None else _bundled("heldout")
        if held is not None:
            try:
                held_seqs = _load_sequences(held, "held-out")
                # evenly spread over all the held-out data, and the exact windows verify picks by default
                parts.append(calibration_windows(held_seqs, config.window, 10, 512))
                parts.append(select_windows(held_seqs, config.window, 256, 0)[0])
            except (VerifyInputError, ExportInputError):  # no usable held-out sequence: the rest still counts
                pass
        return np.concatenate(parts).astype(np.float32), edge_case_windows(config.window, config.in_channels)[1]

    def _reference(self, x: Any) -> Any:
        """The source checkpoint's model on `x` (what verify compares every artifact against)."""
        import numpy as np
        import torch

        if len(x) == 0:
            return np.zeros((0, self.deploy.config.out_dim), np.float32)
        with torch.no_grad():
            return np.concatenate([self.ckpt.model(torch.from_numpy(x[i:i + 256])).numpy()
                                   for i in range(0, len(x), 256)])

    def _executorch(self) -> dict:
        from .executorch import executorch_version, export_executorch

        version = executorch_version()  # ToolMissing -> skipped
        report = export_executorch(self.deploy, self._path("executorch"), self.ref_x)
        check, tol = self._fixed_check("executorch")
        return {"check": check, "tolerance": tol, "runtime_version": version, "executorch_export": report,
                "_detail": f"max diff {check['max_abs_diff']:.2g}"}
