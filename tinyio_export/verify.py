"""`verify`: does every exported artifact still compute what the trained checkpoint computes? Made for CI.

For a checkpoint and an export folder (its manifest.json), checked in this order:

* **checkpoint**: the checkpoint's sha256 (and config) equal the manifest's `source_checkpoint`;
* per artifact of the manifest, each run in its own runtime (`export.runners.load_runner`):
  1. **file**: the file exists and its sha256 equals the manifest's (a file changed after export fails);
  1b. **contents**: precision, input shape and graph form read from the file (`artifact_contents`) match the
     manifest entry and the exporter's slot, whose file name follows the manifest's architecture (tinyio.*,
     rresnet.*);
  2. **tensors**: velocities on a fixed, seeded input set against the checkpoint's model in eval mode, in
     float32 (what is judged) and float64 (reported, to tell export error from float32 rounding). The
     set: windows of real sequences (seeded sample plus the windows holding each channel's extremes) and
     edge cases (zeros, accelerometer saturated at +-16 g, gyro at +-2000 deg/s, step changes). Real
     windows are judged by max |dv| <= tol (fp32 1e-4, fp16 1e-2; int8 by the median, p90 and max of its
     per-window error, `verify_rules`); edge cases,
     whose outputs can be large, by |dv| <= tol * (1 + |v_ref|) for fp32/fp16, int8 edge cases are
     reported only (saturated inputs are clipped by int8 quantization by design). Any non-finite output fails;
  3. **trajectories**: RoNIN reconstruction (`evaluate.evaluate_sequences`) on a few minutes of
     sequences; ATE, RTE, PDE beside the reference's; the mean-ATE change in percent must stay within
     the artifact's bound, either way (fp32 0.1 %, fp16 1 %, int8 5 %; a manifest may only tighten a bound).
     See docs/ci.md for the reasoning behind the numbers;
* **export**: every required format (`--require`, default DEFAULT_REQUIRED) is in the manifest, and it
  lists at least one artifact; **files** (`folder`): every other file is hashed by the manifest or named;
* **budget**: params, FLOPs and peak memory of the deploy model (reparameterized checkpoint) against
  models/<arch>/budget.toml.

Artifacts the manifest lists as failed fail here too; skipped ones are reported as skipped.
"""
from __future__ import annotations

import copy
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ._version import __version__
from .artifact_contents import identity_problems, read_contents
from .budget import check_budget, load_budget
from .checkpoint import Checkpoint, load_checkpoint
from .console import step
from .data.bundled import bundled_sequences_dir
from .data.check_windows import WINDOW_STEP, NoUsableWindows, crop_sequences, edge_case_windows, select_windows
from .evaluate import evaluate_sequences, torch_predictor
from .export.formats import DEFAULT_REQUIRED, FORMATS, arch_named_by, operator_config_path, parse_formats
from .export.formats import slot as slot_of
from .nets import config_to_dict
from .profile import profile_model
from .reparam import reparameterize
from .util.errors import change_pct, first_line
from .util.files import file_sha256
from .util.runners import load_runner
from .verify_report import junit_xml, markdown, terminal
from .verify_rules import effective_bounds, int8_error_figures, tolerance_problems, typical_speed
from .writes import atomic_write_text

MANIFEST_NAME = "manifest.json"

# The bounds by precision are the project's (verify_rules); a manifest can only tighten them.
REL_FLOOR = 1e-3  # m/s: relative errors are |dv| / max(|v_ref|, REL_FLOOR), per component (as the manifest's)
PRECISIONS = ("fp32", "fp16", "int8")

class VerifyInputError(Exception):
    """Input that cannot be verified at all (missing/invalid manifest, no data): exit code 2."""

# ----------------------------------------------------------------------------------------- results
@dataclass
class Check:
    """One check of one thing: status is "passed", "failed" or "skipped"."""

    name: str
    status: str
    message: str
    details: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return self.status != "failed"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "message": self.message, "details": _plain(self.details),
                "seconds": round(self.seconds, 3)}

@dataclass
class ArtifactResult:
    """The checks of one manifest artifact (file, tensors, trajectories; or `export` when it never was made)."""

    name: str
    format: str
    precision: str
    runtime: str
    path: str
    size_bytes: int | None
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def status(self) -> str:
        if not self.passed:
            return "failed"
        return "skipped" if self.checks and all(c.status == "skipped" for c in self.checks) else "passed"

    def check(self, name: str) -> Check | None:
        return next((c for c in self.checks if c.name == name), None)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "format": self.format, "precision": self.precision, "runtime": self.runtime,
                "path": self.path, "size_bytes": self.size_bytes, "status": self.status, "passed": self.passed,
                "checks": [c.to_dict() for c in self.checks]}

@dataclass
class BudgetResult:
    arch: str
    budget_file: str
    deploy_profile: dict[str, Any]
    checks: dict[str, dict[str, Any]]  # metric -> {value, limit, ratio, ok}

    @property
    def passed(self) -> bool:
        return all(c["ok"] for c in self.checks.values())

    def to_dict(self) -> dict[str, Any]:
        return {"arch": self.arch, "budget_file": self.budget_file, "passed": self.passed,
                "deploy_profile": _plain(self.deploy_profile), "checks": _plain(self.checks)}

@dataclass
class VerifyReport:
    """Everything `verify` found. `.passed` is the verdict; render with to_dict/to_junit/to_markdown/format_table."""

    checkpoint: dict[str, Any]
    artifact_dir: str
    manifest: dict[str, Any]
    source: Check
    reference: dict[str, Any]
    inputs: dict[str, Any]
    artifacts: list[ArtifactResult]
    budget: BudgetResult | None
    seconds: float = 0.0
    tinyio_export_version: str = __version__

    @property
    def passed(self) -> bool:
        return self.source.passed and all(a.passed for a in self.artifacts) and (self.budget is None or self.budget.passed)

    def warnings(self) -> list[str]:
        """One line per warning (a manifest tolerance ignored, unexpected files): 'where: what'."""
        return [f"{art.name} {c.name}: {w}" for art in self.artifacts for c in art.checks
                for w in c.details.get("warnings", []) or []]

    def failures(self) -> list[str]:
        """One line per failed check: 'where: what'."""
        lines = [f"checkpoint: {self.source.message}"] if not self.source.passed else []
        for art in self.artifacts:
            lines += [f"{art.name} {c.name}: {c.message}" for c in art.checks if c.status == "failed"]
        if self.budget is not None:
            for metric, c in self.budget.checks.items():
                if not c["ok"]:
                    lines.append(f"budget {metric}: {_fmt_metric(metric, c['value'])} > limit {_fmt_metric(metric, c['limit'])}")
        return lines

    def to_dict(self) -> dict[str, Any]:
        return {
            "passed": self.passed, "tinyio_export_version": self.tinyio_export_version,
            "checkpoint": _plain(self.checkpoint), "artifact_dir": self.artifact_dir, "manifest": _plain(self.manifest),
            "source": self.source.to_dict(), "reference": _plain(self.reference), "inputs": _plain(self.inputs),
            "artifacts": [a.to_dict() for a in self.artifacts],
            "budget": self.budget.to_dict() if self.budget is not None else None,
            "failures": self.failures(), "warnings": self.warnings(), "seconds": round(self.seconds, 3),
        }

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    def to_junit(self, path: str | os.PathLike | None = None) -> str:
        """JUnit XML (one testcase per artifact per check, plus checkpoint and budget); written to `path` if given."""

        text = junit_xml(self)
        if path is not None:
            atomic_write_text(path, text)
        return text

    def to_markdown(self) -> str:

        return markdown(self)

    def format_table(self) -> str:

        return terminal(self)

def _fmt_metric(metric: str, value: float) -> str:
    return f"{value:.3f} MB" if metric == "peak_memory_mb" else f"{int(value):,}"

def _plain(obj: Any) -> Any:
    """JSON-safe copy (numpy scalars/arrays, paths, non-finite floats as strings)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj

# ---------------------------------------------------------------------------------------- manifest
def read_manifest(artifact_dir: str | os.PathLike) -> dict[str, Any]:
    """The manifest of an export folder, validated (VerifyInputError naming the problem)."""
    directory = Path(artifact_dir)
    if not directory.is_dir():
        raise VerifyInputError(f"{directory}: no such artifact directory")
    path = directory / MANIFEST_NAME
    if not path.is_file():
        raise VerifyInputError(f"{path}: no manifest (is {directory} the output folder of `tinyio-export export`?)")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VerifyInputError(f"{path}: not valid JSON ({exc})") from None
    problems = _manifest_problems(manifest, directory)
    if not problems:
        problems = _files_problems(manifest, directory)
    if problems:
        raise VerifyInputError(f"{path}: invalid manifest: {'; '.join(problems)}")
    return manifest

def _files_problems(m: Mapping[str, Any], directory: Path) -> list[str]:
    """The manifest's `files` (every other file the export wrote, hashed): a list of {path, sha256} inside."""
    files = m.get("files", [])
    if not isinstance(files, list):
        return ["files is not a list"]
    root, problems = directory.resolve(), []
    for i, item in enumerate(files):
        if not isinstance(item, dict) or not all(isinstance(item.get(k), str) and item[k] for k in ("path", "sha256")):
            problems.append(f"files[{i}] is not an object with path and sha256")
        elif root not in (root / item["path"]).resolve().parents:
            problems.append(f"files[{i}]: path {item['path']!r} leaves the artifact directory")
    return problems

def _manifest_problems(m: Any, directory: Path) -> list[str]:

    if not isinstance(m, dict):
        return ["not a JSON object"]
    problems = []
    if m.get("schema") != 1:
        problems.append(f"schema is {m.get('schema')!r}, expected 1")
    src = m.get("source_checkpoint")
    if not isinstance(src, dict) or not isinstance(src.get("sha256"), str):
        problems.append("source_checkpoint.sha256 missing")
    arts = m.get("artifacts")
    if not isinstance(arts, list):
        return problems + ["artifacts is not a list"]
    root = directory.resolve()
    for i, a in enumerate(arts):
        label = f"artifacts[{i}]"
        if not isinstance(a, dict):
            problems.append(f"{label} is not an object")
            continue
        label = f"artifact {a.get('name', i)!r}"
        for key in ("name", "format", "path", "runtime", "precision", "sha256"):
            if not isinstance(a.get(key), str) or not a.get(key):
                problems.append(f"{label}: {key} missing")
        if a.get("precision") not in (None, *PRECISIONS) and isinstance(a.get("precision"), str):
            problems.append(f"{label}: unknown precision {a['precision']!r}")
        if isinstance(a.get("path"), str) and root not in (root / a["path"]).resolve().parents:
            problems.append(f"{label}: path {a['path']!r} leaves the artifact directory")
        problems += [f"{label}: {p}" for p in tolerance_problems(a.get("tolerance"))]
    for key in ("skipped", "failed"):
        if not isinstance(m.get(key, []), list):
            problems.append(f"{key} is not a list")
    return problems

# ------------------------------------------------------------------------------------------ inputs
def _load_sequences(data: Any) -> tuple[list[Any], str]:
    from tinyio_runtime.ronin import SequenceFormatError, load_sequences

    if data is None:

        data = bundled_sequences_dir("heldout")
    if isinstance(data, (str, os.PathLike)):
        try:
            return load_sequences(data), str(data)
        except (SequenceFormatError, FileNotFoundError) as exc:
            raise VerifyInputError(str(exc)) from None
    seqs = list(data)
    if not seqs:
        raise VerifyInputError("no sequences given")
    return seqs, f"{len(seqs)} sequences given in memory"

# ----------------------------------------------------------------------------------------- helpers
def _torch_run(model: Any, x: np.ndarray, dtype: Any, batch: int = 256) -> np.ndarray:
    import torch

    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            out.append(model(torch.from_numpy(x[i:i + batch]).to(dtype)).double().numpy())
    return np.concatenate(out) if out else np.zeros((0, 2))

def _errors(y: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    d = np.abs(np.asarray(y, np.float64) - ref)
    rel = d / np.maximum(np.abs(ref), REL_FLOOR)
    scaled = d / (1.0 + np.abs(ref))
    return {"max_abs": float(d.max()) if d.size else 0.0, "mean_abs": float(d.mean()) if d.size else 0.0,
            "max_rel": float(rel.max()) if rel.size else 0.0, "max_scaled": float(scaled.max()) if scaled.size else 0.0}

def _timed(fn: Callable[[], Check]) -> Check:
    start = time.perf_counter()
    check = fn()
    check.seconds = time.perf_counter() - start
    return check

class _Recorder:
    """A predictor wrapper that keeps what it returned (to compare per-window velocities afterwards)."""

    def __init__(self, predict: Callable[[np.ndarray], np.ndarray]) -> None:
        self.predict, self.outputs = predict, []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = np.asarray(self.predict(x), dtype=np.float64)
        self.outputs.append(y)
        return y

    def all(self) -> np.ndarray:
        return np.concatenate(self.outputs) if self.outputs else np.zeros((0, 2))

# ------------------------------------------------------------------------------------------ checks
def _source_check(ckpt: Any, manifest: Mapping[str, Any]) -> Check:

    src = manifest["source_checkpoint"]
    problems = []
    if src.get("sha256") != ckpt.sha256:
        problems.append(f"artifacts were exported from another checkpoint (checkpoint sha256 {ckpt.sha256[:12]}…, "
                        f"manifest source_checkpoint.sha256 {str(src.get('sha256'))[:12]}…, {src.get('path')})")
    ours = config_to_dict(ckpt.config)
    theirs = src.get("config")
    if isinstance(theirs, dict):
        diff = sorted(k for k in set(ours) | set(theirs) if _norm(ours.get(k)) != _norm(theirs.get(k)))
        if diff:
            shown = ", ".join(f"{k}: {ours.get(k)!r} here vs {theirs.get(k)!r} exported" for k in diff[:6])
            problems.append(f"checkpoint of another config ({shown})")
    details = {"checkpoint_sha256": ckpt.sha256, "manifest_sha256": src.get("sha256"), "manifest_path": src.get("path")}
    if problems:
        return Check("checkpoint", "failed", "; ".join(problems), details)
    return Check("checkpoint", "passed", f"sha256 and config match the manifest ({ckpt.sha256[:12]}…)", details)

def _norm(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value

def _file_check(entry: Mapping[str, Any], directory: Path) -> Check:

    path = directory / entry["path"]
    if not path.is_file():
        return Check("file", "failed", f"artifact file missing: {path}", {"path": str(path)})
    sha = file_sha256(path)
    size = path.stat().st_size
    details = {"path": str(path), "sha256": sha, "manifest_sha256": entry["sha256"], "size_bytes": size,
               "manifest_size_bytes": entry.get("size_bytes")}
    if sha != entry["sha256"]:
        return Check("file", "failed", f"file changed after export: sha256 {sha[:12]}… != manifest {entry['sha256'][:12]}… "
                                       f"({path.name}, {size:,} bytes)", details)
    return Check("file", "passed", f"sha256 matches the manifest ({sha[:12]}…)", details)

def _bounds(entry: Mapping[str, Any], speed: float | None = None) -> tuple[dict[str, float], list[str]]:
    """The project's bounds for the entry's precision, tightened (never loosened) by its manifest tolerance."""

    return effective_bounds(entry["precision"], entry.get("tolerance"), speed)

def _tensor_check(entry: Mapping[str, Any], runner: Callable, x_real: np.ndarray, x_edge: np.ndarray,
                  edge_names: list[str], ref: Mapping[str, np.ndarray]) -> Check:

    precision = entry["precision"]
    speed = typical_speed(ref["real32"])
    bounds, notes = _bounds(entry, speed)
    tol = bounds["max_abs"]
    y_real = np.asarray(runner(x_real), np.float64)
    y_edge = np.asarray(runner(x_edge), np.float64) if len(x_edge) else np.zeros((0, 2))
    problems = []
    for label, y, want in (("real", y_real, len(x_real)), ("edge", y_edge, len(x_edge))):
        if y.shape != (want, 2):
            return Check("tensors", "failed", f"output shape {y.shape} on the {label} windows, expected ({want}, 2)")
    bad = [i for i in range(len(x_real)) if not np.isfinite(y_real[i]).all()]
    bad_edge = [edge_names[i] for i in range(len(x_edge)) if not np.isfinite(y_edge[i]).all()]
    if bad or bad_edge:
        problems.append("non-finite output on " + ", ".join(
            ([f"{len(bad)} real windows"] if bad else []) + [f"edge case {n!r}" for n in bad_edge]))
    real32 = _errors(y_real, ref["real32"])
    real64 = _errors(y_real, ref["real64"])
    edge32 = _errors(y_edge, ref["edge32"])
    edge64 = _errors(y_edge, ref["edge64"])
    per_edge = []
    for i, name in enumerate(edge_names):
        e = _errors(y_edge[i:i + 1], ref["edge32"][i:i + 1])
        per_edge.append({"case": name, "reference": ref["edge32"][i].round(6).tolist(), "output": y_edge[i].round(6).tolist(),
                         "max_abs": e["max_abs"], "max_scaled": e["max_scaled"]})
    figures = int8_error_figures(y_real, ref["real32"]) if precision == "int8" else {}
    if np.isfinite(y_real).all():
        for key, label in (("p50_abs", "median"), ("p90_abs", "90th percentile")):
            if key in figures and figures[key] > bounds[key]:
                problems.append(f"{label} per-window |dv| {figures[key]:.3g} m/s > {bounds[key]:.3g} ({precision}; "
                                f"typical speed {speed:.3g} m/s)")
    if np.isfinite(y_real).all() and real32["max_abs"] > tol:
        worst = int(np.argmax(np.abs(y_real - ref["real32"]).max(axis=1)))
        problems.append(f"max |dv| {real32['max_abs']:.3g} m/s > tolerance {tol:g} ({precision}) on real windows "
                        f"(worst window #{worst}: {y_real[worst].round(5).tolist()} vs reference "
                        f"{ref['real32'][worst].round(5).tolist()}; vs float64 reference {real64['max_abs']:.3g})")
    judge_edges = precision in ("fp32", "fp16")
    if judge_edges and not bad_edge and edge32["max_scaled"] > tol:
        worst = max(per_edge, key=lambda e: e["max_scaled"])
        problems.append(f"edge case {worst['case']!r}: |dv| {worst['max_abs']:.3g} m/s > {tol:g}*(1+|v_ref|) "
                        f"(output {worst['output']} vs reference {worst['reference']})")
    details = {
        "precision": precision, "tolerance_max_abs": tol, "bounds": bounds, "int8_error": figures,
        "typical_speed": speed, "warnings": notes,
        "edge_rule": ("|dv| <= tol*(1+|v_ref|)" if judge_edges else "reported only (int8 clips out-of-calibration inputs)"),
        "real_vs_fp32": real32, "real_vs_fp64": real64, "edge_vs_fp32": edge32, "edge_vs_fp64": edge64,
        "edge_cases": per_edge, "windows": int(len(x_real)), "edge_windows": int(len(x_edge)),
    }
    warn = f" [warning: {'; '.join(notes)}]" if notes else ""
    if problems:
        return Check("tensors", "failed", "; ".join(problems) + warn, details)
    if figures:
        edge_note = (f", median {figures['p50_abs']:.3g} <= {bounds['p50_abs']:.3g}, p90 {figures['p90_abs']:.3g} <= "
                     f"{bounds['p90_abs']:.3g}, edge cases max |dv| {edge32['max_abs']:.3g} (reported only)")
        return Check("tensors", "passed", f"max |dv| {real32['max_abs']:.3g} <= {tol:.3g} m/s{edge_note}{warn}",
                     details)
    edge_note = (f", edge cases {edge32['max_scaled']:.2g} scaled" if judge_edges
                 else f", edge cases max |dv| {edge32['max_abs']:.3g} (reported only)")
    return Check("tensors", "passed", f"max |dv| {real32['max_abs']:.3g} <= {tol:g} m/s (vs float64 "
                                      f"{real64['max_abs']:.3g}){edge_note}{warn}", details)

def _trajectory_check(entry: Mapping[str, Any], runner: Callable, sequences: Sequence[Any], ref: Mapping[str, Any],
                      window: int) -> Check:

    if not sequences:
        return Check("trajectories", "skipped", "no sequence longer than a window")
    recorder = _Recorder(runner)
    result = evaluate_sequences(recorder, sequences, window, WINDOW_STEP)
    bounds, notes = _bounds(entry)
    bound = bounds["ate_change_pct"]
    ref_mean = ref["mean"]
    change = {k: change_pct(result["mean"][k], ref_mean[k]) for k in ("ate", "rte", "pde")}
    per_seq = []
    for mine, theirs in zip(result["sequences"], ref["sequences"]):
        per_seq.append({"sequence": mine["sequence"], "frames": mine["frames"],
                        **{k: mine[k] for k in ("ate", "rte", "pde")},
                        **{f"ref_{k}": theirs[k] for k in ("ate", "rte", "pde")},
                        "ate_change_pct": change_pct(mine["ate"], theirs["ate"])})
    velocity = _errors(recorder.all(), ref["velocities"]) if len(recorder.all()) == len(ref["velocities"]) else {}
    details = {"mean": result["mean"], "reference_mean": ref_mean, "change_pct": change, "ate_change_pct": change["ate"],
               "bound_pct": bound, "rule": "either way", "sequences": per_seq, "warnings": notes,
               "velocity_vs_fp32": velocity, "windows": int(len(recorder.all()))}
    ate_change = change["ate"]
    warn = f" [warning: {'; '.join(notes)}]" if notes else ""
    if not np.isfinite(ate_change) or abs(ate_change) > bound:
        return Check("trajectories", "failed",
                     f"mean ATE {result['mean']['ate']:.4f} m vs reference {ref_mean['ate']:.4f} m: change "
                     f"{ate_change:+.3f} % beyond ±{bound:g} % ({entry['precision']}){warn}", details)
    return Check("trajectories", "passed", f"ATE {result['mean']['ate']:.4f} m, change {round(ate_change, 3) + 0.0:+.3f} % "
                                           f"(bound ±{bound:g} %){warn}", details)

def _budget(ckpt: Any, budget: Any) -> BudgetResult:

    deploy = ckpt.model if ckpt.form == "deploy" else reparameterize(ckpt.model)
    profile = profile_model(deploy).as_dict()
    b = load_budget(budget, arch=ckpt.config.arch)
    return BudgetResult(arch=ckpt.config.arch, budget_file=str(b.path), deploy_profile=profile,
                        checks=check_budget(profile, b))

# --------------------------------------------------------------------------------------------- API
def verify(
    ckpt: Any, artifact_dir: str | os.PathLike, *, data: Any = None, budget: Any = None,
    windows: int = 256, seed: int = 0, trajectory_seconds: float = 180.0, names: Iterable[str] | None = None,
    threads: int | None = 1, progress: bool = False, require: Iterable[str] | str | None = None,
) -> VerifyReport:
    """Check every artifact of `artifact_dir` (its manifest.json) against the checkpoint `ckpt`.

    `ckpt`: a checkpoint path or a loaded `Checkpoint`. `data`: a folder of RoNIN-layout sequences or a
    list of loaded sequences (default: the bundled synthetic held-out split). `budget`: a budget TOML
    (default: models/<arch>/budget.toml), or False to skip the budget check. `windows`: real windows in
    the tensor check; `trajectory_seconds`: data per artifact for the trajectory check; `names`: only these
    artifacts; `threads`: torch threads meanwhile (1, the fastest on a shared CPU; None leaves torch's
    setting; ONNX Runtime sessions use one thread); `require`: formats the manifest must hold (names or a
    comma list; default `names` if given, else DEFAULT_REQUIRED: every format the exporter always writes).
    Raises CheckpointError / BudgetError /
    VerifyInputError for unusable input; check failures are in the report (`.passed`, `.failures()`).
    """
    import torch

    names = list(names) if names is not None else None  # read twice below: a generator would be used up
    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        return _verify(ckpt, artifact_dir, data=data, budget=budget, windows=windows, seed=seed,
                       trajectory_seconds=trajectory_seconds, names=names, progress=progress,
                       require=required_formats(require, names))
    finally:
        torch.set_num_threads(previous_threads)

def _verify(ckpt: Any, artifact_dir: str | os.PathLike, *, data: Any, budget: Any, windows: int, seed: int,
            trajectory_seconds: float, names: Iterable[str] | None, progress: bool,
            require: list[str]) -> VerifyReport:

    import torch

    start = time.perf_counter()
    quiet = not progress
    directory = Path(artifact_dir)
    manifest = read_manifest(directory)
    if not isinstance(ckpt, Checkpoint):
        ckpt = load_checkpoint(ckpt)
    model = ckpt.model.eval()
    config = model.config
    window = int(config.window)
    source = _source_check(ckpt, manifest)

    with step("reading data and picking inputs", quiet) as note:
        sequences, data_label = _load_sequences(data)
        try:
            x_real, inputs = select_windows(sequences, window, windows, seed)
        except NoUsableWindows as exc:
            raise VerifyInputError(str(exc)) from None
        edge_names, x_edge = edge_case_windows(window, config.in_channels)
        traj_seqs = crop_sequences(sequences, trajectory_seconds, window)
        inputs.update({"data": data_label, "edge_cases": edge_names,
                       "trajectory_sequences": [{"sequence": s.name, "frames": int(s.n_frames),
                                                 "seconds": round(float(s.duration), 2)} for s in traj_seqs],
                       "trajectory_seconds": round(sum(float(s.duration) for s in traj_seqs), 2)})
        note["detail"] = f"{len(x_real)} windows + {len(x_edge)} edge cases, {inputs['trajectory_seconds']:.0f} s of trajectories"

    with step("reference (checkpoint model, float32 and float64)", quiet) as note:
        model64 = copy.deepcopy(model).double().eval()
        ref = {"real32": _torch_run(model, x_real, torch.float32), "real64": _torch_run(model64, x_real, torch.float64),
               "edge32": _torch_run(model, x_edge, torch.float32), "edge64": _torch_run(model64, x_edge, torch.float64)}
        del model64

        recorder = _Recorder(torch_predictor(model))
        ref_traj = evaluate_sequences(recorder, traj_seqs, window, WINDOW_STEP) if traj_seqs else {"mean": {}, "sequences": []}
        ref_traj["velocities"] = recorder.all()
        reference = {
            "model": f"{ckpt.form}-form checkpoint model, eval mode, torch {torch.__version__}",
            "fp32_vs_fp64_real": _errors(ref["real32"], ref["real64"]),
            "fp32_vs_fp64_edge": _errors(ref["edge32"], ref["edge64"]),
            "trajectory": {"mean": ref_traj["mean"], "sequences": ref_traj["sequences"]},
        }
        note["detail"] = f"float32 vs float64 max |dv| {reference['fp32_vs_fp64_real']['max_abs']:.2g} m/s"

    wanted = set(names) if names is not None else None
    results: list[ArtifactResult] = []
    for entry in manifest["artifacts"]:
        if wanted is not None and entry["name"] not in wanted:
            continue
        with step(f"{entry['name']} ({entry['format']}, {entry['precision']}, {entry['runtime']})", quiet) as note:
            res = ArtifactResult(name=entry["name"], format=entry["format"], precision=entry["precision"],
                                 runtime=entry["runtime"], path=entry["path"], size_bytes=entry.get("size_bytes"))
            res.checks.append(_timed(lambda: _file_check(entry, directory)))
            file_check = res.checks[-1]
            if file_check.details.get("size_bytes") is not None:
                res.size_bytes = file_check.details["size_bytes"]
            res.checks.append(_timed(lambda: _contents_check(entry, directory, config, manifest)))
            runner = None
            if (directory / entry["path"]).is_file():
                try:
                    runner = load_runner(entry, directory)
                except Exception as exc:  # a corrupt file, a runtime that cannot load it
                    res.checks.append(Check("tensors", "failed", f"cannot load in {entry['runtime']}: {first_line(exc)}"))
            else:
                res.checks.append(Check("tensors", "skipped", "not run: artifact file missing"))
            if runner is not None:
                res.checks.append(_timed(lambda: _guarded("tensors", lambda: _tensor_check(
                    entry, runner, x_real, x_edge, edge_names, ref))))
                res.checks.append(_timed(lambda: _guarded("trajectories", lambda: _trajectory_check(
                    entry, runner, traj_seqs, ref_traj, window))))
            else:
                res.checks.append(Check("trajectories", "skipped", "not run: artifact could not be loaded"))
            note["detail"] = "ok" if res.passed else "FAILED: " + "; ".join(c.name for c in res.checks if c.status == "failed")
        results.append(res)

    for item in manifest.get("failed", []) or []:
        if wanted is None or item.get("name") in wanted:
            results.append(ArtifactResult(name=str(item.get("name")), format=str(item.get("format", "-")), precision="-",
                                          runtime="-", path="-", size_bytes=None,
                                          checks=[Check("export", "failed", f"export failed: {item.get('error', '?')}")]))
    for item in manifest.get("skipped", []) or []:
        if wanted is None or item.get("name") in wanted:
            status, why = ("failed", "required format not exported") if item.get("name") in require else (
                "skipped", "not exported")
            results.append(ArtifactResult(name=str(item.get("name")), format=str(item.get("format", "-")), precision="-",
                                          runtime="-", path="-", size_bytes=None,
                                          checks=[Check("export", status, f"{why}: {item.get('reason', '?')}")]))

    results += _required_results(manifest, require)
    if wanted is None:
        results.append(_folder_result(manifest, directory))

    budget_result = None
    if budget is not False:
        with step("budget (deploy model)", quiet):
            budget_result = _budget(ckpt, budget)

    return VerifyReport(
        checkpoint={"path": str(ckpt.path), "sha256": ckpt.sha256, "form": ckpt.form, "arch": config.arch},
        artifact_dir=str(directory),
        manifest={k: manifest.get(k) for k in ("schema", "tinyio_export_version", "created_utc", "torch", "onnxruntime",
                                               "reference_inputs")},
        source=source, reference=reference, inputs=inputs, artifacts=results, budget=budget_result,
        seconds=time.perf_counter() - start,
    )

# an unexpected file with one of these suffixes is a model (or builds a runtime) that no check has seen: a failure
MODEL_SUFFIXES = (".onnx", ".ort", ".pt", ".pth", ".ptl", ".pte", ".tflite", ".mlmodel", ".config")

def required_formats(require: Iterable[str] | str | None, names: Iterable[str] | None = None) -> list[str]:
    """The formats a manifest must hold: `require` (names, a comma list, 'all', or 'none'), else `names`, else
    DEFAULT_REQUIRED. VerifyInputError for an unknown name."""

    if require is None:
        return list(names) if names is not None else list(DEFAULT_REQUIRED)
    if isinstance(require, str) and require.strip().lower() == "none":
        return []
    try:
        return parse_formats(require)
    except ValueError as exc:
        raise VerifyInputError(f"--require: {exc}") from None

def _required_results(manifest: Mapping[str, Any], require: Sequence[str]) -> list[ArtifactResult]:
    """A failed `export` check for every required format the manifest lacks, and one for an empty manifest."""
    listed = {a["name"] for a in manifest["artifacts"]}
    failed = {str(f.get("name")) for f in manifest.get("failed", []) or [] if isinstance(f, Mapping)}
    skipped = {str(s.get("name")) for s in manifest.get("skipped", []) or [] if isinstance(s, Mapping)}
    out = []
    if not manifest["artifacts"]:
        out.append(("manifest", "the manifest lists no artifacts: nothing was verified"))
    for name in require:
        if name not in listed and name not in failed and name not in skipped:
            out.append((name, f"required format {name} is not in the manifest (deleted, or not exported; "
                              "--require names the formats this folder must hold)"))
    return [ArtifactResult(name=name, format="-", precision="-", runtime="-", path="-", size_bytes=None,
                           checks=[Check("export", "failed", message)]) for name, message in out]

def _folder_result(manifest: Mapping[str, Any], directory: Path) -> ArtifactResult:
    """Every file in the folder is the manifest, an artifact, or one of its hashed `files`; others are named."""

    known = {MANIFEST_NAME} | {a["path"] for a in manifest["artifacts"]}
    problems, warnings, checked = [], [], []
    for item in manifest.get("files", []) or []:
        known.add(item["path"])
        path = directory / item["path"]
        if not path.is_file():
            problems.append(f"{item['path']} is missing")
        elif file_sha256(path) != item["sha256"]:
            problems.append(f"{item['path']} changed after export (sha256 {file_sha256(path)[:12]}… != manifest "
                            f"{item['sha256'][:12]}…)")
        else:
            checked.append(item["path"])
    unexpected = sorted(p.relative_to(directory).as_posix() for p in directory.rglob("*")
                        if (p.is_file() or p.is_symlink()) and p.relative_to(directory).as_posix() not in known)
    models = [u for u in unexpected if Path(u).suffix.lower() in MODEL_SUFFIXES]
    others = [u for u in unexpected if u not in models]
    if models:
        problems.append(f"unexpected model file(s) the manifest does not hash: {', '.join(models[:8])}")
    if others:
        warnings.append(f"unexpected file(s), not verified: {', '.join(others[:8])}"
                        + (f" … ({len(others)} in all)" if len(others) > 8 else ""))
    details = {"hashed": checked, "unexpected": unexpected, "unexpected_models": models, "warnings": warnings}
    if problems:
        check = Check("files", "failed", "; ".join(problems + warnings), details)
    else:
        check = Check("files", "passed", f"{len(known)} file(s) accounted for"
                      + (f"; warning: {warnings[0]}" if warnings else ""), details)
    return ArtifactResult(name="folder", format="-", precision="-", runtime="-", path=".", size_bytes=None,
                          checks=[check])

def _contents_check(entry: Mapping[str, Any], directory: Path, config: Any, manifest: Mapping[str, Any]) -> Check:
    """Precision, input shape and graph form read from the file, against its manifest entry and its slot.

    The slot is the exporter's for the manifest's architecture (`source_checkpoint.arch`, else the
    checkpoint's), file name included: `rresnet.*` in a TinyIO manifest, or `tinyio.*` in an R-ResNet one, fails.
    """

    path = directory / entry["path"]
    if not path.is_file():
        return Check("contents", "skipped", "not read: artifact file missing")
    arch = manifest["source_checkpoint"].get("arch") or config.arch
    slot, problems = _slot_problems(entry, arch)
    try:
        facts = read_contents(path, entry["runtime"])
    except Exception as exc:  # not the format it claims to be
        return Check("contents", "failed", f"cannot read {path.name} as {entry['format']}: {first_line(exc)}")
    problems += identity_problems(entry, slot, facts, config, manifest["source_checkpoint"].get("sha256"))
    details = {k: v for k, v in facts.items() if k != "metadata"}
    if problems:
        return Check("contents", "failed", f"{path.name}: " + "; ".join(problems), details)
    if not facts.get("read"):
        return Check("contents", "skipped", facts.get("reason", "not read"), details)
    shape = f"batch {facts.get('batch', '?')}, window {facts.get('window', '?')}"
    return Check("contents", "passed", f"{facts['precision']}, {shape} as the slot and the manifest say", details)

def _slot_problems(entry: Mapping[str, Any], arch: str) -> tuple[dict[str, Any] | None, list[str]]:
    """The exporter's slot for `entry` in an `arch` export, and how the entry differs from it (one line each)."""

    if entry["name"] not in FORMATS:
        return None, [f"{entry['name']!r} is not a slot of the exporter ({', '.join(FORMATS)})"]
    try:
        slot = slot_of(entry["name"], arch)
    except ValueError as exc:  # an architecture the exporter has no file names for
        return None, [f"manifest source_checkpoint.arch: {exc}"]
    problems = []
    named_for = arch_named_by(entry["path"])
    if entry["path"] != slot["path"] and named_for not in (None, arch):
        problems.append(f"named for {named_for}, but the manifest's architecture is {arch} "
                        f"(its {entry['name']} file is {slot['path']})")
    differ = [k for k in ("path", "format", "runtime", "precision", "batch") if entry.get(k) != slot[k]
              and not (k == "path" and problems)]
    if differ:
        problems.append("the manifest entry differs from the slot's " + ", ".join(
            f"{k} ({entry.get(k)!r} vs {slot[k]!r})" for k in differ))
    config_name = entry.get("required_operators_config")
    if entry["name"] == "ort" and config_name is not None and config_name != operator_config_path(arch):
        problems.append(f"its operator config {config_name} is not the {arch} export's {operator_config_path(arch)}")
    return slot, problems

def _guarded(name: str, fn: Callable[[], Check]) -> Check:
    try:
        return fn()
    except Exception as exc:  # the runtime raised on our inputs: that is a failed check, not a crash
        return Check(name, "failed", f"runtime error: {first_line(exc)}")
