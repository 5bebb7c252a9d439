"""`export_artifacts`: a checkpoint to every phone format in FORMATS, each checked, with a manifest.

Always from the deploy (fused, BatchNorm-free) model, loaded once. Everything is written into a hidden staging
folder beside `out_dir` (each file under a temporary name, renamed when complete) that replaces `out_dir` only at
the end, so an interrupted export leaves nothing that looks finished and an existing folder is never
half-overwritten. A format that fails is listed in `failed` (its file is not kept), one whose tool is missing in
`skipped`; the others are still written. `exit_code(manifest)` maps that to 0 / 1 / 2.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from ..checkpoint import Checkpoint, load_checkpoint
from ..data.bundled import bundled_split_path
from ..data.check_windows import WINDOW_STEP
from ..nets import config_to_dict
from ..paths import bundled_checkpoint
from ..quantize import calibration_windows
from ..writes import check_free_space, guarded_output, refuse_overlaps
from . import manifest as mf
from .conformance import write_conformance_kit
from .context import ExportContext
from .errors import ExportInputError
from .formats import FORMATS, parse_formats
from .inputs import calibration_folder, load_sequences_for
from .step import ExportOptions


def exit_code(manifest: dict) -> int:
    """0 all requested formats written; 2 unusable input or a missing tool for an explicitly requested format;
    1 any other failure (a failed numeric check or ATE criterion, an exporter error)."""
    if any(f.get("kind") in ("input", "tool") for f in manifest.get("failed", [])) or any(
            s.get("requested_explicitly") for s in manifest.get("skipped", [])):
        return 2
    return 1 if manifest.get("failed") else 0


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


def export_inputs(checkpoint: Any, calib_dir: Any = None, heldout_dir: Any = None) -> dict[str, Any]:
    """What an export reads (what its --out must not be, contain or lie inside): the checkpoint and the data."""
    if isinstance(checkpoint, Checkpoint):
        path = checkpoint.path
    else:
        path = checkpoint if checkpoint is not None else bundled_checkpoint()
    return {"the checkpoint": path,
            "the calibration data": calib_dir if calib_dir is not None else bundled_split_path("calib"),
            "the held-out data": heldout_dir if heldout_dir is not None else bundled_split_path("heldout")}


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
    explicit = formats is not None
    try:
        wanted = parse_formats(formats)
    except ValueError as exc:
        raise ExportInputError(str(exc)) from None
    out = Path(out_dir)
    refuse_overlaps({"--out": out}, export_inputs(checkpoint, calib_dir, heldout_dir))
    with guarded_output(out, directory=True):  # symlink, mount point, read-only, a live export; stale staging
        _prepare_out(out, force)
        ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
        return _export_locked(ckpt, out, wanted, explicit, calib_dir=calib_dir, ate_fn=ate_fn, progress=progress,
                              heldout_dir=heldout_dir, latency_runs=latency_runs, max_calib_windows=max_calib_windows,
                              reference_count=reference_count, max_excluded=max_excluded)


def _export_locked(ckpt: Any, out: Path, wanted: list[str], explicit: bool, *, calib_dir: Any, ate_fn: Any,
                   progress: bool, heldout_dir: Any, latency_runs: int, max_calib_windows: int, reference_count: int,
                   max_excluded: int | None) -> dict:
    reference_model = ckpt.model.eval()
    deploy = ckpt.deploy_model()
    config = deploy.config

    # data: calibration (int8 + reference inputs), held-out (int8's default ATE criterion)
    calib_path: Path | None = None
    calib_seqs: list = []
    if calib_dir is not None or any(FORMATS[name].precision == "int8" for name in wanted):  # the int8 rows calibrate
        calib_path = calibration_folder(calib_dir)
        calib_seqs = load_sequences_for(calib_path, "calibration" if calib_dir is not None else "bundled calibration")
    calib_windows = None
    if calib_seqs:
        calib_windows = calibration_windows(calib_seqs, config.window, WINDOW_STEP, max_calib_windows)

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
                        calibration_data=str(calib_path) if calib_path else None,
                        calibration_windows_max=int(max_calib_windows))
        source = {"path": str(ckpt.path) if ckpt.path else None, "sha256": ckpt.sha256, "form": ckpt.form,
                  "arch": config.arch, "config": config_to_dict(config)}
        manifest = mf.new_manifest(source, ref_info)
        ctx = ExportContext(staging, work, deploy, ckpt, ref_x, ref_y, manifest, progress, explicit)
        options = ExportOptions(calib_windows=calib_windows, calib_path=calib_path, ate_fn=ate_fn,
                                heldout_dir=heldout_dir, latency_runs=latency_runs, max_excluded=max_excluded)
        for base in ctx.run(wanted, options):  # written only because others are made from it
            ctx.path(base).unlink(missing_ok=True)
        shutil.rmtree(work, ignore_errors=True)
        manifest["conformance"] = write_conformance_kit(staging, manifest)
        manifest["files"] = mf.folder_files(staging, manifest)
        mf.write_manifest(staging, manifest)
        _swap_in(staging, out)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return manifest
