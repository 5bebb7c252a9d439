"""`DIR/manifest.json`: what was exported, from what, and how each file was checked (schema 1).

The verify step codes against this schema (docs/export.md shows an example):

    {"schema": 1, "tinyio_export_version", "created_utc", "torch", "onnxruntime",
     "source_checkpoint": {"path", "sha256", "form", "arch", "config"},
     "reference_inputs": {"seed", "count", "description", "file", ...},
     "artifacts": [{"name", "format", "path", "runtime", "runtime_version", "precision", "batch", "opset",
                    "size_bytes", "sha256", "tolerance", "export_check", ...format-specific}],
     "skipped": [{"name", "reason"}], "failed": [{"name", "error", "kind"}],
     "files": [{"path", "sha256", "size_bytes"}]}   # every other file written (reference inputs, ORT's op config)

Also here: the seeded reference inputs every artifact is checked on. What each format's entry holds is
`formats.FORMATS`'s row; its file name follows the architecture (`formats.artifact_path`).
"""
from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._version import __version__
from ..util.files import artifact_sha256, artifact_size, atomic_write, file_sha256, within_artifact

SCHEMA = 1
MANIFEST_NAME = "manifest.json"
REFERENCE_NAME = "reference_inputs.npz"

REFERENCE_SEED = 0
REFERENCE_COUNT = 64
# Random windows at the real input scale (gravity-aligned frame): gyro N(0, 0.5 rad/s), accel x/y
# N(0, 1.5 m/s^2), accel z 9.81 + N(0, 1.5 m/s^2).
_GYRO_STD, _ACCEL_STD, _GRAVITY = 0.5, 1.5, 9.81


def reference_inputs(window: int = 200, *, seed: int = REFERENCE_SEED, count: int = REFERENCE_COUNT,
                     data_windows: np.ndarray | None = None, channels: int = 6) -> tuple[np.ndarray, dict[str, Any]]:
    """The fixed input set every artifact is checked on, and its manifest description.

    Up to half of `count` come from `data_windows` (evenly spaced over them, e.g. calibration windows),
    the rest are seeded random windows at the real input scale.
    """
    n_data = 0 if data_windows is None or len(data_windows) == 0 else min(count // 2, len(data_windows))
    parts = []
    if n_data:
        idx = np.linspace(0, len(data_windows) - 1, n_data).round().astype(int)
        parts.append(np.asarray(data_windows[idx], np.float32))
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(count - n_data, channels, window)).astype(np.float32)
    scale = np.array([_GYRO_STD] * 3 + [_ACCEL_STD] * 3, np.float32)[:channels, None]
    rand = noise * scale
    if channels >= 6:
        rand[:, 5] += _GRAVITY
    parts.append(rand)
    x = np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)
    description = (f"{n_data} calibration windows (evenly spaced) + {count - n_data} seeded random windows "
                   f"(numpy default_rng({seed}).normal; gyro std {_GYRO_STD} rad/s, accel x/y std {_ACCEL_STD} m/s^2, "
                   f"accel z {_GRAVITY} + std {_ACCEL_STD} m/s^2); shape [{count}, {channels}, {window}] float32")
    return x, {"seed": seed, "count": count, "data_windows": n_data, "random_windows": count - n_data,
               "description": description}


def save_reference(path: Path, inputs: np.ndarray, outputs: np.ndarray) -> None:
    """`inputs` and the train-form model's `outputs` on them, for checks without the checkpoint."""
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.savez(handle, inputs=inputs, outputs=outputs)

    atomic_write(path, write)


def load_reference(directory: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    with np.load(Path(directory) / REFERENCE_NAME) as data:
        return data["inputs"], data["outputs"]


def max_diffs(got: np.ndarray, want: np.ndarray) -> dict[str, float]:
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    if got.shape != want.shape:
        raise ValueError(f"output shape {got.shape} != reference {want.shape}")
    diff = np.abs(got - want)
    if not np.all(np.isfinite(got)):
        return {"max_abs_diff": float("inf"), "max_rel_diff": float("inf")}
    rel = diff / np.maximum(np.abs(want), 1e-3)  # relative to |reference|, floored at 1 mm/s
    return {"max_abs_diff": float(diff.max(initial=0.0)), "max_rel_diff": float(rel.max(initial=0.0))}


def artifact_entry(name: str, directory: Path, *, fixed: Mapping[str, Any], runtime_version: str,
                   tolerance: Mapping[str, Any], check: Mapping[str, Any], opset: int | None = None,
                   **extra: Any) -> dict[str, Any]:
    """One `artifacts` entry: the format's `fixed` fields (`formats.slot`: path, format, runtime, precision, batch),
    then the file's size and sha256 read from the written file (a package directory: `util.files.tree_sha256`),
    its tolerance, check and format-specific fields."""
    path = directory / fixed["path"]
    entry: dict[str, Any] = {"name": name, **fixed, "runtime_version": runtime_version}
    if opset is not None:
        entry["opset"] = opset
    entry.update(size_bytes=artifact_size(path), sha256=artifact_sha256(path), tolerance=dict(tolerance),
                 export_check=dict(check))
    entry.update(extra)
    return entry


def folder_files(directory: Path, manifest: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every file in `directory` besides the manifest and the artifacts (a package's files are its artifact's),
    hashed (verify checks them too)."""
    artifacts = {a["path"] for a in manifest.get("artifacts", [])} | {MANIFEST_NAME}
    files = sorted(p for p in Path(directory).rglob("*") if p.is_file())
    return [{"path": p.relative_to(directory).as_posix(), "sha256": file_sha256(p), "size_bytes": p.stat().st_size}
            for p in files if not within_artifact(p.relative_to(directory).as_posix(), artifacts)]


def new_manifest(source: Mapping[str, Any], reference: Mapping[str, Any]) -> dict[str, Any]:
    import onnxruntime
    import torch

    return {
        "schema": SCHEMA, "tinyio_export_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "torch": str(torch.__version__), "onnxruntime": onnxruntime.__version__,
        "source_checkpoint": dict(source), "reference_inputs": dict(reference),
        "artifacts": [], "skipped": [], "failed": [], "files": [],
    }


def write_manifest(directory: Path, manifest: Mapping[str, Any]) -> Path:
    text = json.dumps(manifest, indent=2, default=_json_default) + "\n"
    return atomic_write(directory / MANIFEST_NAME, lambda tmp: Path(tmp).write_text(text))


def find_artifact(manifest: Mapping[str, Any], name: str) -> dict[str, Any] | None:
    return next((a for a in manifest.get("artifacts", []) if a.get("name") == name), None)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
