"""Evaluation on recordings the runtime reads (Android sensor logs, CSV, Sensor Logger and phyphox exports, RoNIN),
one walk at a time.

Every walk goes through the runtime's own input path, :func:`tinyio_runtime.reckoner.model_windows` (validated,
resampled onto the model's grid, rotated into its frame: what `DeadReckoner` streams on a phone), for a torch
checkpoint and an ONNX file alike; velocities are integrated in the streaming convention and the trajectory
starts at the ground truth's position. Scored as `tinyio-reckon` scores (:func:`tinyio_runtime.replay.score_recording`):
waypoints and dense ground truth in another frame aligned (best 2-D rotation + translation), RoNIN sequences with
their rotor by RoNIN's unaligned ATE/RTE/PDE. With ``baseline="pdr"`` every walk with ground truth also gets the
model beside the step counter and standing still, whole walk and 30 s pieces, each aligned
(:func:`tinyio_runtime.replay.baseline_comparison`), and the medians per group (folder, or a pattern of the name).

A walk that cannot be read is skipped with its reason (the caller exits 1); a walk that gives no estimate or
covers fewer than two waypoints is listed as not scored.
"""
from __future__ import annotations

import os
import re
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Sequence

import numpy as np

from tinyio_runtime import android, phyphox, sensorlogger, tables
from tinyio_runtime.io import CSV_IMU_COLUMNS, RecordingError, read_recording
from tinyio_runtime.metrics import interpolate_positions, stream_trajectory
from tinyio_runtime.reckoner import model_windows
from tinyio_runtime.replay import MODEL_NAME, PDR_NAME, baseline_comparison, score_recording
from tinyio_runtime.ronin import DATA_FILE

from .console import table
from .evaluate import Predictor

WAYPOINT_KEYS = ("path_length_ratio", "path_length_ratio_full", "waypoint_error", "zero_velocity_error",
                 "error_ratio")
DENSE_KEYS = ("ate", "rte", "pde")
ALIGNED_KEYS = ("path_length_ratio", "error", "zero_velocity_error", "error_ratio")
BASELINE_NAMES = (MODEL_NAME, PDR_NAME)


def _is_recording_folder(folder: Path) -> bool:
    """A RoNIN sequence folder, or a Sensor Logger / phyphox export unpacked into a folder (its own CSVs)."""
    if (folder / DATA_FILE).is_file():
        return True
    direct = {p.name: tables.Source(p) for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() == ".csv"}
    if not direct:
        return False
    files = tables.FileSet(folder, direct)
    return sensorlogger.is_sensor_logger(files) or phyphox.is_phyphox(files)


def _is_recording_file(path: Path) -> bool:
    name = path.name.lower()
    if name.endswith(android.GZ_LOG_SUFFIXES) or (name.endswith((".txt", ".log")) and android.sniff_android_log(path)):
        return True
    if name.endswith(".zip"):
        return True  # a Sensor Logger or phyphox export; read_recording says when it is neither
    if name.endswith((".csv", ".csv.gz")):
        try:
            first = tables.Source(path).head(4096).split(b"\n", 1)[0].decode("utf-8", "replace").lstrip("\ufeff")
        except RecordingError:
            return True  # unreadable: listed, so that it is reported
        names, _ = tables.split_header(first, ",")
        return all(c in names for c in CSV_IMU_COLUMNS)
    return False


def find_recordings(data: str | os.PathLike) -> list[Path]:
    """The recordings at ``data``: the file itself; a folder that is one recording (RoNIN sequence, unpacked
    Sensor Logger or phyphox export); else every recording in the folder's tree, in name order: Android logs
    (as :func:`tinyio_runtime.android.find_android_logs`), CSVs (``.csv``, ``.csv.gz``) with the recording header,
    zip exports, RoNIN sequence folders and unpacked exports. Hidden files and folders are left out."""
    root = Path(data)
    if root.is_file():
        return [root]
    if not root.is_dir():
        return []
    if _is_recording_folder(root):
        return [root]
    found = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and d != "__MACOSX")
        here = Path(folder)
        if here != root and _is_recording_folder(here):
            found.append(here)
            dirs[:] = []
            continue
        found.extend(here / f for f in sorted(files) if not f.startswith(".") and _is_recording_file(here / f))
    return sorted(found)


def group_of(path: Path, root: Path, pattern: Optional[str] = None) -> str:
    """The group a walk's medians go into: the first group (or the match) of ``pattern`` searched in the
    walk's file name; without a pattern, or when it does not match, the walk's folder relative to ``root``
    (``"."`` for the root itself)."""
    m = re.search(pattern, path.name) if pattern else None
    if m:
        return m.group(1) if m.groups() else m.group(0)
    try:
        rel = path.parent.relative_to(root) if path != root else Path(".")
    except ValueError:
        rel = path.parent
    return rel.as_posix() or "."


def evaluate_recording(predict: Predictor, rec, window: int, step: int, rate_hz: float, *,
                       baseline: Optional[str] = None, step_length_model: str = "fixed") -> dict[str, Any]:
    """One walk: ``{"walk", "path", "seconds", "gt_kind", "orientation", "estimates", "metrics" (or None), "note",
    "baselines"}``; ``baselines`` (``baseline="pdr"``, with ground truth) is
    :func:`tinyio_runtime.replay.baseline_comparison`'s comparison."""
    row: dict[str, Any] = {"walk": rec.name, "path": str(rec.path), "seconds": round(rec.duration, 3),
                           "gt_kind": rec.gt_kind if rec.has_gt else None, "malformed_rows": rec.malformed_rows,
                           "orientation": rec.meta.get("orientation"), "metrics": None, "note": None,
                           "baselines": None}
    X, t_end = model_windows(rec, window, step, rate_hz)
    velocities = np.asarray(predict(X), dtype=np.float64).reshape(-1, 2) if X.shape[0] else np.zeros((0, 2))
    ok = np.isfinite(velocities).all(axis=1)  # the reckoner does not integrate non-finite outputs either
    velocities, t_end = velocities[ok], t_end[ok]
    row["estimates"] = int(t_end.shape[0])
    if t_end.shape[0] == 0:
        row["note"] = f"no estimate: no {window / rate_hz:g} s stretch of usable samples"
        return row
    dt = step / rate_hz
    t_est = np.concatenate([[t_end[0] - dt], t_end])
    origin = interpolate_positions(rec.gt_t, rec.gt_xy, t_est[:1])[0] if rec.has_gt else np.zeros(2)
    pos = stream_trajectory(velocities, dt, origin)
    if not rec.has_gt:
        row["note"] = "no ground truth"
        return row
    row["metrics"] = score_recording(t_est, pos, rec, 12000 if rec.kind == "ronin" else None)
    if row["metrics"] is None:
        row["note"] = ("fewer than 2 waypoints inside the estimate's time span" if rec.gt_kind == "waypoints" else
                       "ground truth does not overlap the estimate")
    elif baseline == "pdr":
        row["baselines"], _ = baseline_comparison(t_est, pos, rec, step_length_model=step_length_model)
    return row


def _medians(rows: Sequence[dict], keys: Iterable[str]) -> dict[str, float]:
    out = {}
    for k in keys:
        vals = [r["metrics"][k] for r in rows if np.isfinite(r["metrics"].get(k, np.nan))]
        out[k] = float(np.median(vals)) if vals else float("nan")
    return out


def _median_of(rows: Sequence[dict], get: Callable[[dict], float]) -> float:
    vals = [v for v in (get(r) for r in rows) if v is not None and np.isfinite(v)]
    return float(np.median(vals)) if vals else float("nan")


def _part_medians(rows: Sequence[dict], part: str) -> Optional[dict[str, Any]]:
    """Medians over walks of one part (``"whole"`` or ``"window"``) of their baseline comparisons."""
    rows = [r for r in rows if r["baselines"][part] is not None]
    if not rows:
        return None
    out: dict[str, Any] = {"walks": len(rows)}
    for name in BASELINE_NAMES:
        out[name] = {k: _median_of(rows, lambda r, k=k, n=name: r["baselines"][part][n][k])
                     for k in ("error", "error_ratio", "path_length_ratio")}
    out["standing_still"] = {"error": _median_of(rows, lambda r: r["baselines"][part]["standing_still"]["error"])}
    out["model_wins"] = sum(1 for r in rows if r["baselines"][part][MODEL_NAME]["error"]
                            < r["baselines"][part][PDR_NAME]["error"])
    return out


def baseline_medians(rows: Sequence[dict], groups: dict[str, str]) -> dict[str, Any]:
    """Per group (``groups``: walk path -> group) and for ``"all"``: the medians of the model's, the step
    counter's and standing still's aligned errors, error ratios and path length ratios, whole walk and 30 s
    pieces, and on how many walks the model's error is below the step counter's."""
    compared = [r for r in rows if r.get("baselines")]
    out = {}
    for group in sorted({groups[r["path"]] for r in compared}) + ["all"]:
        members = [r for r in compared if group == "all" or groups[r["path"]] == group]
        out[group] = {"walks": len(members), "whole": _part_medians(members, "whole"),
                      "window": _part_medians(members, "window")}
    return out


def evaluate_recordings(predict: Predictor, paths: Sequence[Path], window: int, step: int, rate_hz: float, *,
                        progress: Callable[[str], None] | None = None, baseline: Optional[str] = None,
                        orientation: str = "auto", root: Optional[Path] = None, group_by: Optional[str] = None,
                        step_length_model: str = "fixed") -> dict[str, Any]:
    """Every walk in ``paths`` (read with ``orientation``); returns per-walk rows, the waypoint, aligned-dense and
    RoNIN medians, the walks better than zero velocity (``error_ratio < 1``), the walks skipped (unreadable:
    ``{"path", "reason"}``) and, with ``baseline="pdr"``, :func:`baseline_medians` per group (:func:`group_of`
    with ``root`` and ``group_by``) under ``"baseline_medians"``."""
    rows, skipped = [], []
    start = time.perf_counter()
    for path in paths:
        try:
            rec = read_recording(path, orientation=orientation)
        except RecordingError as exc:
            skipped.append({"path": str(path), "reason": str(exc)})
        else:
            rows.append(evaluate_recording(predict, rec, window, step, rate_hz, baseline=baseline,
                                           step_length_model=step_length_model))
        if progress is not None:
            progress(Path(path).name)
    wp = [r for r in rows if r["metrics"] is not None and r["gt_kind"] == "waypoints"]
    aligned = [r for r in rows if r["metrics"] is not None and r["gt_kind"] == "dense" and r["metrics"]["aligned"]]
    dense = [r for r in rows if r["metrics"] is not None and r["gt_kind"] == "dense" and not r["metrics"]["aligned"]]
    result: dict[str, Any] = {
        "walks": rows, "skipped": skipped, "window": window, "step": step, "sample_rate_hz": rate_hz,
        "scored_waypoints": len(wp), "scored_dense": len(dense) + len(aligned), "scored_dense_aligned": len(aligned),
        "not_scored": [{"walk": r["walk"], "reason": r["note"]} for r in rows if r["metrics"] is None],
        "elapsed_s": time.perf_counter() - start,
    }
    if wp:
        result["waypoint_median"] = _medians(wp, WAYPOINT_KEYS)
        result["better_than_zero_velocity"] = sum(1 for r in wp if r["metrics"]["error_ratio"] < 1.0)
    if aligned:
        result["aligned_median"] = _medians(aligned, ALIGNED_KEYS)
        result["better_than_zero_velocity_aligned"] = sum(1 for r in aligned if r["metrics"]["error_ratio"] < 1.0)
    if dense:
        result["dense_median"] = _medians(dense, DENSE_KEYS)
        result["dense_mean"] = {k: float(np.mean([r["metrics"][k] for r in dense])) for k in DENSE_KEYS}
    if baseline == "pdr":
        base = Path(root) if root is not None else Path(os.path.commonpath([str(Path(p)) for p in paths] or ["."]))
        groups = {r["path"]: group_of(Path(r["path"]), base, group_by) for r in rows}
        result["baseline_medians"] = baseline_medians(rows, groups)
        compared = [r for r in rows if r["baselines"]]
        result["baseline"] = {"pdr": compared[0]["baselines"]["pdr"]["definition"] if compared else None,
                              "alignment": "each trajectory aligned onto the ground truth (best 2-D rotation + "
                                           "translation), the whole walk and each 30 s piece on its own"}
    return result


def _cells(part: Optional[dict]) -> list[str]:
    if part is None:
        return ["-"] * 5
    return [f"{part[MODEL_NAME]['error_ratio']:.2f}", f"{part[PDR_NAME]['error_ratio']:.2f}",
            f"{part['standing_still']['error']:.2f}", f"{part[MODEL_NAME]['path_length_ratio']:.2f}",
            f"{part[PDR_NAME]['path_length_ratio']:.2f}"]


def format_baseline_tables(result: dict[str, Any]) -> list[str]:
    """The model vs the step counter vs standing still: per walk, then the medians per group, whole walk and
    30 s pieces (error ratios to standing still, standing still's error, path length ratios)."""
    rows = [r for r in result["walks"] if r.get("baselines")]
    heads = ["model/still", "pdr/still", "still m", "path model", "path pdr"]
    body = [[r["walk"], f"{r['seconds']:.0f}", *_cells(r["baselines"]["whole"]), *_cells(r["baselines"]["window"])]
            for r in rows]
    lines = ["model vs step counter vs standing still, each aligned onto the ground truth (whole walk | 30 s pieces, "
             "each aligned on its own)",
             table(["walk", "s", *heads, *(f"30s {h}" for h in heads)], body), ""]
    group_rows = []
    for group, med in result["baseline_medians"].items():
        whole, window = med["whole"], med["window"]
        wins = (f"{whole['model_wins']}/{whole['walks']}" if whole else "-",
                f"{window['model_wins']}/{window['walks']}" if window else "-")
        group_rows.append([group, med["walks"], *_cells(whole), wins[0], *_cells(window), wins[1]])
    lines.append("medians per group (model wins: walks where the model's error is below the step counter's)")
    lines.append(table(["group", "walks", *heads, "model wins", *(f"30s {h}" for h in heads), "30s model wins"],
                       group_rows))
    if result.get("baseline", {}).get("pdr"):
        lines.append(f"step counter: {result['baseline']['pdr']}")
    return lines


def format_recordings_report(result: dict[str, Any]) -> str:
    """The per-walk tables (waypoints, dense) with their medians, then skipped and unscored walks."""
    lines = []
    wp = [r for r in result["walks"] if r["metrics"] is not None and r["gt_kind"] == "waypoints"]
    if wp:
        def cells(m):
            return [f"{m['path_length_ratio']:.2f}", f"{m['path_length_ratio_full']:.2f}",
                    f"{m['waypoint_error']:.2f}", f"{m['zero_velocity_error']:.2f}", f"{m['error_ratio']:.2f}"]
        body = [[r["walk"], f"{r['seconds']:.0f}", r["metrics"]["waypoints"], *cells(r["metrics"])] for r in wp]
        body.append(["median", "", "", *cells(result["waypoint_median"])])
        lines.append(table(["walk", "s", "waypoints", "path ratio", "(full)", "error m", "zero-vel m", "ratio"],
                           body))
        lines.append(f"\n{len(wp)} walks with waypoints: better than zero velocity on "
                     f"{result['better_than_zero_velocity']} of {len(wp)}; medians: path length ratio "
                     f"{result['waypoint_median']['path_length_ratio']:.3f}, waypoint error "
                     f"{result['waypoint_median']['waypoint_error']:.2f} m, ratio to zero velocity "
                     f"{result['waypoint_median']['error_ratio']:.3f}")
    aligned = [r for r in result["walks"] if r["metrics"] is not None and r["gt_kind"] == "dense"
               and r["metrics"]["aligned"]]
    if aligned:
        body = [[r["walk"], f"{r['seconds']:.0f}", *(f"{r['metrics'][k]:.2f}" for k in ALIGNED_KEYS)] for r in aligned]
        body.append(["median", "", *(f"{result['aligned_median'][k]:.2f}" for k in ALIGNED_KEYS)])
        lines.append(("\n" if lines else "") + "dense ground truth in its own frame: aligned (best 2-D rotation + "
                     "translation) at the truth sampled every second\n"
                     + table(["walk", "s", "path ratio", "error m", "still m", "ratio"], body))
    dense = [r for r in result["walks"] if r["metrics"] is not None and r["gt_kind"] == "dense"
             and not r["metrics"]["aligned"]]
    if dense:
        body = [[r["walk"], f"{r['seconds']:.0f}", *(f"{r['metrics'][k]:.3f}" for k in DENSE_KEYS)] for r in dense]
        body.append(["median", "", *(f"{result['dense_median'][k]:.3f}" for k in DENSE_KEYS)])
        lines.append(("\n" if lines else "") + "RoNIN sequences (their rotor puts the estimate in the ground truth's "
                     "frame: unaligned)\n" + table(["walk", "s", "ATE", "RTE", "PDE"], body))
    if result.get("baseline_medians"):
        lines.append("\n" + "\n".join(format_baseline_tables(result)))
    bad = [r for r in result["walks"] if r["malformed_rows"]]
    if bad:
        listed = ", ".join(f"{r['walk']} {r['malformed_rows']}" for r in bad[:5]) + (" ..." if len(bad) > 5 else "")
        lines.append(f"malformed lines skipped: {sum(r['malformed_rows'] for r in bad)} in {len(bad)} walks "
                     f"({listed})")
    for r in result["not_scored"]:
        lines.append(f"not scored  {r['walk']}: {r['reason']}")
    for s in result["skipped"]:
        lines.append(f"SKIPPED  {s['reason']}")
    return "\n".join(lines)
