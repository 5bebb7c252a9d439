"""The checks of one artifact against the checkpoint: file, contents, tensors, trajectories; and the budget."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..artifact_contents import identity_problems, read_contents
from ..budget import check_budget, load_budget
from ..data.check_windows import WINDOW_STEP
from ..evaluate import evaluate_sequences
from ..export.formats import FORMATS, arch_named_by, operator_config_path
from ..export.formats import slot as slot_of
from ..nets import config_to_dict
from ..profile import profile_model
from ..util.errors import change_pct, first_line
from ..util.files import artifact_exists, artifact_sha256, artifact_size
from ..util.runs import run_torch
from ..verify_rules import effective_bounds, int8_error_figures, project_bounds, typical_speed
from .compare import metadata_problems
from .results import BudgetResult, Check

# The bounds by precision are the project's (verify_rules); a manifest can only tighten them.
REL_FLOOR = 1e-3  # m/s: relative errors are |dv| / max(|v_ref|, REL_FLOOR), per component (as the manifest's)


def reference_run(model: Any, x: np.ndarray, dtype: Any) -> np.ndarray:
    """The reference model on `x` in `dtype` (float32: what is judged; float64: to tell export error from
    float32 rounding), as float64."""
    return run_torch(model, x, batch=256, dtype=dtype).astype(np.float64)


def velocity_errors(y: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    d = np.abs(np.asarray(y, np.float64) - ref)
    rel = d / np.maximum(np.abs(ref), REL_FLOOR)
    scaled = d / (1.0 + np.abs(ref))
    return {"max_abs": float(d.max()) if d.size else 0.0, "mean_abs": float(d.mean()) if d.size else 0.0,
            "max_rel": float(rel.max()) if rel.size else 0.0, "max_scaled": float(scaled.max()) if scaled.size else 0.0}


def timed(fn: Callable[[], Check]) -> Check:
    start = time.perf_counter()
    check = fn()
    check.seconds = time.perf_counter() - start
    return check


class Recorder:
    """A predictor wrapper that keeps what it returned (to compare per-window velocities afterwards)."""

    def __init__(self, predict: Callable[[np.ndarray], np.ndarray]) -> None:
        self.predict, self.outputs = predict, []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = np.asarray(self.predict(x), dtype=np.float64)
        self.outputs.append(y)
        return y

    def all(self) -> np.ndarray:
        return np.concatenate(self.outputs) if self.outputs else np.zeros((0, 2))


def source_check(ckpt: Any, manifest: Mapping[str, Any]) -> Check:
    src = manifest["source_checkpoint"]
    problems = []
    if src.get("sha256") != ckpt.sha256:
        problems.append(f"artifacts were exported from another checkpoint (checkpoint sha256 {ckpt.sha256[:12]}…, "
                        f"manifest source_checkpoint.sha256 {str(src.get('sha256'))[:12]}…, {src.get('path')})")
    if src.get("arch") not in (None, ckpt.config.arch):  # the file names and slots follow it: the checkpoint's counts
        problems.append(f"the manifest names architecture {src.get('arch')!r}, the checkpoint is {ckpt.config.arch}")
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


def file_check(entry: Mapping[str, Any], directory: Path) -> Check:
    """The artifact exists and has the manifest's sha256 (a package directory: one hash over all its files)."""
    path = directory / entry["path"]
    if not artifact_exists(path):
        return Check("file", "failed", f"artifact file missing: {path}", {"path": str(path)})
    sha = artifact_sha256(path)
    size = artifact_size(path)
    details = {"path": str(path), "sha256": sha, "manifest_sha256": entry["sha256"], "size_bytes": size,
               "manifest_size_bytes": entry.get("size_bytes")}
    if sha != entry["sha256"]:
        return Check(
            "file",
            "failed",
            f"file changed after export: sha256 {sha[:12]}… != manifest {entry['sha256'][:12]}… "
            f"({path.name}, {size:,} bytes)",
            details,
        )
    return Check("file", "passed", f"sha256 matches the manifest ({sha[:12]}…)", details)


def _bounds(entry: Mapping[str, Any], speed: float | None = None) -> tuple[dict[str, float], list[str]]:
    """The project's bounds for the entry's precision, tightened (never loosened) by its manifest tolerance."""
    return effective_bounds(entry["precision"], entry.get("tolerance"), speed)


def tensor_check(entry: Mapping[str, Any], runner: Callable, x_real: np.ndarray, x_edge: np.ndarray,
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
    real32 = velocity_errors(y_real, ref["real32"])
    real64 = velocity_errors(y_real, ref["real64"])
    edge32 = velocity_errors(y_edge, ref["edge32"])
    edge64 = velocity_errors(y_edge, ref["edge64"])
    per_edge = []
    for i, name in enumerate(edge_names):
        e = velocity_errors(y_edge[i:i + 1], ref["edge32"][i:i + 1])
        per_edge.append(
            {
                "case": name,
                "reference": ref["edge32"][i].round(6).tolist(),
                "output": y_edge[i].round(6).tolist(),
                "max_abs": e["max_abs"],
                "max_scaled": e["max_scaled"],
            }
        )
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
        "precision": precision,
        "tolerance_max_abs": tol,
        "bounds": bounds,
        "int8_error": figures,
        "typical_speed": speed,
        "warnings": notes,
        "edge_rule": (
            "|dv| <= tol*(1+|v_ref|)" if judge_edges else "reported only (int8 clips out-of-calibration inputs)"
        ),
        "real_vs_fp32": real32,
        "real_vs_fp64": real64,
        "edge_vs_fp32": edge32,
        "edge_vs_fp64": edge64,
        "edge_cases": per_edge,
        "windows": int(len(x_real)),
        "edge_windows": int(len(x_edge)),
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


def trajectory_check(entry: Mapping[str, Any], runner: Callable, sequences: Sequence[Any], ref: Mapping[str, Any],
                      window: int) -> Check:
    if not sequences:
        return Check("trajectories", "skipped", "no sequence longer than a window")
    recorder = Recorder(runner)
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
    velocity = (
        velocity_errors(recorder.all(), ref["velocities"]) if len(recorder.all()) == len(ref["velocities"]) else {}
    )
    details = {
        "mean": result["mean"],
        "reference_mean": ref_mean,
        "change_pct": change,
        "ate_change_pct": change["ate"],
        "bound_pct": bound,
        "rule": "either way",
        "sequences": per_seq,
        "warnings": notes,
        "velocity_vs_fp32": velocity,
        "windows": int(len(recorder.all())),
    }
    ate_change = change["ate"]
    warn = f" [warning: {'; '.join(notes)}]" if notes else ""
    if not np.isfinite(ate_change) or abs(ate_change) > bound:
        return Check("trajectories", "failed",
                     f"mean ATE {result['mean']['ate']:.4f} m vs reference {ref_mean['ate']:.4f} m: change "
                     f"{ate_change:+.3f} % beyond ±{bound:g} % ({entry['precision']}){warn}", details)
    return Check(
        "trajectories",
        "passed",
        f"ATE {result['mean']['ate']:.4f} m, change {round(ate_change, 3) + 0.0:+.3f} % (bound ±{bound:g} %){warn}",
        details,
    )


def budget_check(ckpt: Any, budget: Any) -> BudgetResult:
    deploy = ckpt.deploy_model()
    profile = profile_model(deploy).as_dict()
    b = load_budget(budget, arch=ckpt.config.arch)
    return BudgetResult(arch=ckpt.config.arch, budget_file=str(b.path), deploy_profile=profile,
                        checks=check_budget(profile, b))


def contents_check(entry: Mapping[str, Any], directory: Path, config: Any, manifest: Mapping[str, Any],
                   weights: Callable[[], Mapping[str, Any]] | None = None,
                   expected_metadata: Mapping[str, str] | None = None) -> Check:
    """Precision, input shape and graph form read from the file, against its manifest entry and its slot.

    The slot is the exporter's for the manifest's architecture (`source_checkpoint.arch`, else the
    checkpoint's), file name included: `rresnet.*` in a TinyIO manifest, or `tinyio.*` in an R-ResNet one, fails.
    A Core ML package is also held to the I/O contract and its weights to `weights()` (the checkpoint's deploy
    model's, `util.mlpackage.reference_weights`), what Linux can check of it. `expected_metadata`: the `tinyio.*`
    keys the exporter writes for this checkpoint and the slot's precision; the file's must be exactly these.
    """

    path = directory / entry["path"]
    if not artifact_exists(path):
        return Check("contents", "skipped", "not read: artifact file missing")
    arch = config.arch  # the checkpoint's, not the manifest's: the file names follow what was exported from
    slot, problems = _slot_problems(entry, arch)
    try:
        reference = weights() if weights is not None and entry["runtime"] == "coreml" else None
        facts = read_contents(path, entry["runtime"], config=config, weights=reference)
    except Exception as exc:  # not the format it claims to be
        return Check("contents", "failed", f"cannot read {path.name} as {entry['format']}: {first_line(exc)}")
    problems += identity_problems(entry, slot, facts, config, manifest["source_checkpoint"].get("sha256"))
    if expected_metadata is not None and facts.get("read") and "metadata" in facts:
        problems += metadata_problems(facts["metadata"], expected_metadata, "its tinyio.* metadata")
    details = {k: v for k, v in facts.items() if k != "metadata"}
    if problems:
        return Check("contents", "failed", f"{path.name}: " + "; ".join(problems), details)
    if not facts.get("read"):
        return Check("contents", "skipped", facts.get("reason", "not read"), details)
    shape = f"batch {facts.get('batch', '?')}, window {facts.get('window', '?')}"
    message = f"{facts['precision']}, {shape} as the slot and the manifest say"
    if isinstance(facts.get("weights"), dict):
        w = facts["weights"]
        message += (f"; I/O contract, {sum(facts['ops'].values())} ops; {w['compared']} weight tensors as the "
                    f"checkpoint's deploy model's ({w['rule']}; max |dw| {w['max_abs_diff']:.2g})")
    return Check("contents", "passed", message, details)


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


def guarded(name: str, fn: Callable[[], Check]) -> Check:
    try:
        return fn()
    except Exception as exc:  # the runtime raised on our inputs: that is a failed check, not a crash
        return Check(name, "failed", f"runtime error: {first_line(exc)}")


def batch_check(entry: Mapping[str, Any], runner: Callable, x: np.ndarray, kinds: Sequence[str], ref: np.ndarray,
                batches: Sequence[int], speed: float) -> Check:
    """The file on inputs drawn for this run (`kinds`: 'real', 'still' or 'edge' per window), fed at each of
    `batches` windows per call (a phone streams at 1; the reckoner batches up to its chunk), against the
    checkpoint's model (`ref`) and against the file's own outputs in one batch.

    At every batch size: the outputs equal the one-batch outputs within the precision's tolerance (int8: its
    median bound); fp32 / fp16: max |dv| <= tol on real and still windows, tol * (1 + |v_ref|) on edge cases;
    int8: the median and the max of the per-window error on real windows within their bounds (a p90 of a few
    dozen windows drawn afresh is too noisy to judge by: the tensor check judges it), the still-phone windows'
    median within the p90 bound; edge cases only finite. Any non-finite output fails. int8's max is judged here
    by the project's rule alone: a manifest's `max_abs` is the largest error measured on the export's windows, a
    tail figure that windows drawn afresh exceed at random (the tensor check holds the fixed windows to it)."""
    bounds, notes = _bounds(entry, speed)
    kinds = np.asarray(kinds)
    real, still, edge = kinds == "real", kinds == "still", kinds == "edge"
    int8 = entry["precision"] == "int8"
    same_tol = bounds["p50_abs"] if int8 else bounds["max_abs"]
    if int8:
        bounds = {**bounds, "max_abs": project_bounds("int8", speed)["max_abs"]}
    problems, per_batch = [], {}
    whole = np.asarray(runner(x), np.float64).reshape(-1, 2) if len(x) else np.zeros((0, 2))
    for batch in batches:
        y = np.concatenate([np.asarray(runner(x[i:i + batch]), np.float64).reshape(-1, 2)
                            for i in range(0, len(x), batch)]) if len(x) else np.zeros((0, 2))
        if y.shape != ref.shape:
            problems.append(f"batch {batch}: output shape {list(y.shape)}, expected {list(ref.shape)}")
            continue
        err = np.abs(y - ref)
        err[~np.isfinite(y)] = np.inf
        per_window = err.max(axis=1)
        figures = {"max_abs_real": float(per_window[real].max(initial=0.0)),
                   "max_abs_still": float(per_window[still].max(initial=0.0)),
                   "max_scaled_edge": float((err[edge] / (1 + np.abs(ref[edge]))).max(initial=0.0)),
                   "vs_one_batch": float(np.abs(y - whole).max(initial=0.0)) if whole.shape == y.shape else None}
        found = []
        if not np.isfinite(y).all():
            found.append(f"non-finite output on {int((~np.isfinite(y)).any(axis=1).sum())} window(s)")
        else:
            if figures["vs_one_batch"] is not None and not figures["vs_one_batch"] <= same_tol:
                found.append(f"outputs differ from the file's own in one batch by {figures['vs_one_batch']:.3g} m/s "
                             f"(> {same_tol:.3g})")
            if int8:
                got = int8_error_figures(y[real], ref[real])
                still_median = float(np.median(per_window[still])) if still.any() else 0.0
                figures.update(got, still_median=still_median)
                found += [f"{label} {got[key]:.3g} > {bounds[key]:.3g}" for key, label in
                          (("p50_abs", "median |dv|"), ("max_abs", "max |dv|")) if got[key] > bounds[key]]
                if still_median > bounds["p90_abs"] or figures["max_abs_still"] > bounds["max_abs"]:
                    found.append(f"still-phone windows off by {still_median:.3g} m/s (median), "
                                 f"{figures['max_abs_still']:.3g} (max)")
            else:
                tol = bounds["max_abs"]
                for key, label in (("max_abs_real", "real"), ("max_abs_still", "still-phone")):
                    if figures[key] > tol:
                        found.append(f"max |dv| {figures[key]:.3g} m/s on {label} windows > {tol:g}")
                if figures["max_scaled_edge"] > tol:
                    found.append(f"edge cases {figures['max_scaled_edge']:.3g} scaled > {tol:g}")
        per_batch[str(batch)] = figures
        if found:
            problems.append(f"batch {batch}: " + ", ".join(found))
    details = {"batches": list(batches), "windows": {k: int((kinds == k).sum()) for k in ("real", "still", "edge")},
               "bounds": bounds, "bound_notes": notes, "per_batch": per_batch}  # notes: the tensor check warns
    if problems:
        return Check("batches", "failed", "; ".join(problems), details)
    worst = max((f["max_abs_real"] for f in per_batch.values()), default=0.0)
    return Check("batches", "passed", f"batches {', '.join(map(str, batches))} on {len(x)} windows drawn for this "
                                      f"run (real, still phone, edge): max |dv| {worst:.3g} on real windows", details)
