"""LiteRT (TFLite) flatbuffers (`.tflite`): fp32, and an int8 variant chosen between static full-int8 and
dynamic-range int8. Optional: needs the `litert` extra (litert-torch converts, ai-edge-quantizer quantizes
dynamic-range, ai-edge-litert runs).

Both files are converted from the 2-D graph form (`forms.MOBILE`, `mobile.to_mobile`), fixed batch 1: the 1-D
graph converts too, but its static full-int8 file fails to load (LiteRT's int8 SOFTMAX wants an output scale of
1/256, and DPAA's softmax of its two fusion logits gets another), while the 2-D form has that softmax
precomputed as constants; and XNNPACK runs 2-D convs natively. The input is named `imu`, the output `velocity`.

The static candidate is PT2E-quantized in torch and converted; ai-edge-quantizer's static int8 of the fp32 file
fails to prepare on XNNPACK here. The dynamic-range candidate is quantized from the fp32 `.tflite`
(`quantize.tflite`); when it misses the criterion its first layers are kept in float, one more at a time
(the first, per-sensor stem conv is the one dynamic-range activations hurt most), until one meets it.

The int8 candidates are judged by verify's int8 rules (verify_rules) with the search's margin: the mean ATE on
the held-out sequences within +-`INT8_SEARCH_MARGIN` x 5 % of the fp32 .tflite's (and on verify's default int8
trajectory crops of them, `verify_rules.trajectory_seconds_for`, when those are not the whole data), and the
median / p90 per-window error below `INT8_SEARCH_MARGIN` x the project's int8 ceilings; of those that
pass, the fastest (batch 1, one thread, interleaved rounds, median) is kept. Both candidates' figures go into
the manifest entry; when neither passes the format fails.
"""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch import nn

from .. import console
from ..data.check_windows import WINDOW_STEP, crop_sequences
from ..quantize import INT8_SEARCH_MARGIN, default_ate_fn
from ..quantize.tflite import quantize_dynamic, tflite_layer_groups
from ..util.errors import ToolMissing, change_pct, first_line
from ..util.files import atomic_write
from ..util.runners import litert_runner
from ..util.timing import interleaved_times
from ..verify_rules import (
    INT8_ATE_CHANGE_PCT,
    int8_error_figures,
    project_bounds,
    trajectory_seconds_for,
    typical_speed,
)
from .errors import CheckFailed, ExportInputError
from .inputs import heldout_folder, load_sequences_for
from .int8 import measured_tolerance
from .mobile import to_mobile
from .step import ExportOptions, FormatContext

INSTALL_HINT = 'pip install -c constraints.txt -e ".[litert]"'
STATIC_CALIB_WINDOWS = 128  # windows the static candidate is calibrated on (batch 1 through histogram observers)
LITERT_MAX_FLOAT_LAYERS = 8  # the dynamic-range search's limit, as fp16's: beyond it the file is int8 in name only
# a candidate's ATE change must stay within this, not just verify's ±5 %: verify and users judge other crops of
# other data (dynamic-range int8 of the bundled model: -4.88 % on deploy's 60 s crops, -5.73 % on verify's 180 s)
ATE_LIMIT_PCT = INT8_SEARCH_MARGIN * INT8_ATE_CHANGE_PCT


def litert_version() -> str:
    """'litert-torch X / ai-edge-litert Y'; raises ToolMissing when either cannot be imported."""
    try:
        with console.captured("importing litert-torch"):  # TensorFlow's and torchao's import-time logs
            import ai_edge_litert.interpreter  # noqa: F401
            import litert_torch  # noqa: F401
    except Exception as exc:  # ImportError, or a broken install
        raise ToolMissing(f"litert-torch / ai-edge-litert are not installed ({first_line(exc)}); "
                          f"install them with `{INSTALL_HINT}` to write the .tflite files") from None
    from importlib.metadata import version

    return f"litert-torch {version('litert-torch')} / ai-edge-litert {version('ai-edge-litert')}"


class _Named(nn.Module):
    """The 2-D graph with the project's tensor names: input `imu`, output `velocity` (the signature's names)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, imu: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"velocity": self.net(imu)}


def _quiet() -> None:
    os.environ.setdefault("LITERT_TORCH_SHOW_PROGRESS", "n")  # the converter's progress tree, per step


def with_metadata(data: bytes, metadata: Mapping[str, str]) -> bytes:
    """The flatbuffer `data` with `metadata` as its metadata entries (name -> UTF-8 bytes, as the ONNX files'
    metadata_props), which the runtime's LiteRT backend and verify read."""
    import flatbuffers
    from ai_edge_litert import schema_py_generated as schema

    model = schema.ModelT.InitFromPackedBuf(data, 0)
    if any((b.offset or 0) > 1 for b in model.buffers):  # repacking would drop the data after the flatbuffer
        raise ValueError("cannot add metadata to a .tflite whose constants lie after the flatbuffer")
    model.metadata = [m for m in (model.metadata or []) if not m.name.decode().startswith("tinyio.")]
    for key, value in metadata.items():
        buffer = schema.BufferT()
        buffer.data = np.frombuffer(str(value).encode("utf-8"), np.uint8)
        model.buffers.append(buffer)
        entry = schema.MetadataT()
        entry.name, entry.buffer = key.encode(), len(model.buffers) - 1
        model.metadata.append(entry)
    builder = flatbuffers.Builder(len(data) + 4096)
    builder.Finish(model.Pack(builder), file_identifier=b"TFL3")
    return bytes(builder.Output())


def _save(edge_model: Any, path: Path, metadata: Mapping[str, str]) -> None:
    def write(tmp: Path) -> None:
        edge_model.export(str(tmp))
        tmp.write_bytes(with_metadata(tmp.read_bytes(), metadata))

    atomic_write(path, write)


def export_litert(deploy: nn.Module, path: Path, probe: np.ndarray, metadata: Mapping[str, str]) -> dict[str, Any]:
    """Convert the 2-D graph form to an fp32 `.tflite` (batch 1), written atomically; returns its report."""
    _quiet()
    import litert_torch

    example = torch.from_numpy(np.ascontiguousarray(probe[:1], dtype=np.float32))
    start = time.perf_counter()
    _save(litert_torch.convert(_Named(to_mobile(deploy)).eval(), (), {"imu": example}), path, metadata)
    return {"converter": litert_version(), "graph_form": "mobile (export.mobile.to_mobile)", "batch": 1,
            "convert_seconds": round(time.perf_counter() - start, 2), "input": "imu", "output": "velocity"}


def convert_static_int8(deploy: nn.Module, path: Path, probe: np.ndarray, calib: np.ndarray,
                        metadata: Mapping[str, str]) -> None:
    """PT2E static int8 of the 2-D graph: per-channel int8 weights, int8 activations calibrated on `calib`
    (batch 1), converted by litert-torch."""
    _quiet()
    import litert_torch
    from litert_torch.quantize import pt2e_quantizer as pq
    from litert_torch.quantize.quant_config import QuantConfig
    from torchao.quantization.pt2e import move_exported_model_to_eval, quantize_pt2e

    example = torch.from_numpy(np.ascontiguousarray(probe[:1], dtype=np.float32))
    quantizer = pq.PT2EQuantizer().set_global(
        pq.get_symmetric_quantization_config(is_per_channel=True, is_dynamic=False))
    graph = torch.export.export(_Named(to_mobile(deploy)).eval(), (), {"imu": example}).module()
    graph = quantize_pt2e.prepare_pt2e(graph, quantizer)
    with torch.no_grad():
        for window in calib:
            graph(imu=torch.from_numpy(np.ascontiguousarray(window[None], dtype=np.float32)))
    graph = move_exported_model_to_eval(quantize_pt2e.convert_pt2e(graph, fold_quantize=False))
    _save(litert_torch.convert(graph, (), {"imu": example}, quant_config=QuantConfig(pt2e_quantizer=quantizer)), path,
          metadata)


def compare_latency(paths: dict[str, Path], runs: int = 300, rounds: int = 3, warmup: int = 10,
                    window: int = 200, channels: int = 6) -> dict[str, dict[str, float]]:
    """Batch-1, one-thread latency (ms) of each `.tflite` on LiteRT with XNNPACK, in interleaved rounds."""
    x = np.random.default_rng(0).normal(size=(1, channels, window)).astype(np.float32)
    runners = {name: litert_runner(p, 1) for name, p in paths.items()}
    seconds = interleaved_times({name: (lambda run=run: run(x)) for name, run in runners.items()}, rounds=rounds,
                                runs_per_round=max(1, runs // rounds), warmup=warmup)
    ms = {name: np.asarray(t) * 1e3 for name, t in seconds.items()}
    return {name: {"median_ms": round(float(np.median(t)), 4), "p90_ms": round(float(np.percentile(t, 90)), 4),
                   "runs": len(t)} for name, t in ms.items()}


def _judge(path: Path, ate_fns: dict[str, Callable[[Path], float]], float_ates: dict[str, float], x: np.ndarray,
           reference: np.ndarray) -> dict[str, Any]:
    """One candidate's figures and whether it meets the int8 criterion (module docstring) on every ATE basis."""
    y = litert_runner(path, 1)(x)
    figures = int8_error_figures(y, reference)
    ceilings = project_bounds("int8", typical_speed(reference))
    changes = {basis: change_pct(float(fn(path)), float_ates[basis]) for basis, fn in ate_fns.items()}
    over = [f"ATE change {v:+.2f} % ({basis}; limit ±{ATE_LIMIT_PCT:g} %)" for basis, v in changes.items()
            if not abs(v) <= ATE_LIMIT_PCT]
    if not all(figures[k] <= INT8_SEARCH_MARGIN * ceilings[k] for k in ("p50_abs", "p90_abs")):
        over.append("per-window error above the int8 ceilings")
    return {"ate_change_pct": next(iter(changes.values())), "ate_change_pct_by_basis": changes,
            "error_vs_fp32": figures, "size_bytes": path.stat().st_size, "meets": not over,
            "why_not": "; ".join(over) or None}


def _ate_fns(opts: ExportOptions, held_seqs: list, window: int) -> dict[str, Callable[[Path], float]]:
    """The ATE bases a candidate is judged on: the caller's `ate_fn`, or the held-out sequences (the ONNX int8
    criterion) and verify's default trajectory crops of them (so the export writes no file verify then refuses)."""
    if opts.ate_fn is not None:  # e.g. deploy's, on the crops its verify judges
        return {"the caller's ate_fn": opts.ate_fn}
    crops = crop_sequences(held_seqs, trajectory_seconds_for("int8"), window)  # what verify judges int8 files on
    bases = {"held-out sequences": default_ate_fn(held_seqs, window, WINDOW_STEP)}
    if [s.n_frames for s in crops] != [s.n_frames for s in held_seqs]:  # more held-out data than verify reads
        bases["verify's int8 trajectory crops"] = default_ate_fn(crops, window, WINDOW_STEP)
    return bases


def _static_candidate(ctx: FormatContext, calib: np.ndarray) -> Path | str:
    """Static full-int8 (PT2E, calibrated on up to `STATIC_CALIB_WINDOWS` of `calib`) in the work folder: its
    path, or the error that stopped it (a static file may convert but fail to prepare)."""
    path = ctx.work / "litert-int8" / "static.tflite"
    path.parent.mkdir(parents=True, exist_ok=True)
    step = max(1, len(calib) // STATIC_CALIB_WINDOWS)
    try:
        convert_static_int8(ctx.deploy, path, ctx.ref_x, calib[::step][:STATIC_CALIB_WINDOWS], ctx.meta["int8"])
        litert_runner(path, 1)(ctx.ref_x[:1])  # loads and runs
    except Exception as exc:
        ctx.say(f"static: failed ({first_line(exc)})")
        return first_line(exc)
    return path


def _dynamic_search(ctx: FormatContext, fp32: Path, judge: Callable[[Path], dict[str, Any]]) -> tuple[Path, dict]:
    """Dynamic-range int8 of the fp32 file (`quantize.tflite`), keeping its first 0, 1, 2, ... layers in float
    (up to `LITERT_MAX_FLOAT_LAYERS`) until a file meets the criterion: the first that does, else the one
    closest to it by ATE. Returns its path and figures, with every attempt's."""
    data = with_metadata(fp32.read_bytes(), ctx.meta["int8"])  # before: the quantizer keeps it, writing offsets
    groups = tflite_layer_groups(data)
    attempts: list[dict[str, Any]] = []
    best: tuple[Path, dict[str, Any]] | None = None
    work = ctx.work / "litert-int8"
    work.mkdir(parents=True, exist_ok=True)
    for k in range(min(LITERT_MAX_FLOAT_LAYERS, len(groups) - 1) + 1):
        path = work / f"dynamic-{k}.tflite"
        keep = [name for _, names in groups[:k] for name in names]
        path.write_bytes(quantize_dynamic(data, keep))
        figures = {**judge(path), "float_layers": [layer for layer, _ in groups[:k]]}
        attempts.append({key: figures[key] for key in ("float_layers", "ate_change_pct_by_basis", "meets")})
        ctx.say(f"dynamic, {k} layer(s) in float: {_outcome(figures)}")
        if best is None or figures["meets"] or _worst_ate(figures) < _worst_ate(best[1]):
            best = (path, figures)
        if figures["meets"]:
            break
    assert best is not None
    return best[0], {**best[1], "attempts": attempts}


def _outcome(figures: Mapping[str, Any]) -> str:
    """A candidate's ATE change, and why it fails when it does (the progress line)."""
    return f"ATE {figures['ate_change_pct']:+.2f} %" + ("" if figures["meets"] else f" (fails: {figures['why_not']})")


def _worst_ate(figures: Mapping[str, Any]) -> float:
    return max(abs(v) for v in figures["ate_change_pct_by_basis"].values())


def write_litert(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `litert` format: the fp32 `.tflite` of the 2-D graph, batch 1 (skipped without the extra)."""
    version = litert_version()  # ToolMissing -> skipped
    with console.captured("litert"):  # the converter's and TensorFlow's logs (fd 2 included)
        report = export_litert(ctx.deploy, ctx.path("litert"), ctx.ref_x, ctx.meta["fp32"])
        check, tol = ctx.fixed_check("litert")
    return {"check": check, "tolerance": tol, "runtime_version": version, "litert_export": report,
            "_detail": f"max diff {check['max_abs_diff']:.2g}, {report['convert_seconds']:.0f} s"}


def write_litert_int8(ctx: FormatContext, opts: ExportOptions) -> dict:
    """The `litert-int8` format: the fastest int8 candidate that meets the int8 criterion (module docstring)."""
    version = litert_version()
    with console.captured("litert-int8"):  # the converter's, quantizer's and TensorFlow's logs (fd 2 included)
        return _write_litert_int8(ctx, opts, version)


def _write_litert_int8(ctx: FormatContext, opts: ExportOptions, version: str) -> dict:
    fp32 = ctx.built("litert")
    calib = opts.calib_windows
    if calib is None or len(calib) == 0:
        raise ExportInputError("no calibration data: pass --calib DATA (a folder of RoNIN-layout sequences)")
    window = ctx.deploy.config.window
    held_seqs = load_sequences_for(heldout_folder(opts.heldout_dir), "held-out")
    ate_fns = _ate_fns(opts, held_seqs, window)
    x, _ = ctx.search_windows(opts)
    x = x[np.linspace(0, len(x) - 1, min(256, len(x))).round().astype(int)]
    reference = litert_runner(fp32, 1)(x).astype(np.float64)
    float_ates = {basis: float(fn(fp32)) for basis, fn in ate_fns.items()}
    judge = lambda p: _judge(p, ate_fns, float_ates, x, reference)  # noqa: E731
    static = _static_candidate(ctx, calib)
    dynamic, dynamic_figures = _dynamic_search(ctx, fp32, judge)
    paths = {"dynamic": dynamic, **({"static": static} if isinstance(static, Path) else {})}
    candidates: dict[str, dict[str, Any]] = {"dynamic": dynamic_figures}
    if isinstance(static, Path):
        candidates["static"] = judge(static)
        ctx.say(f"static: {_outcome(candidates['static'])}")
    else:
        candidates["static"] = {"meets": False, "why_not": f"conversion or loading failed: {static}"}
    latency = compare_latency({"fp32": fp32, **paths}, runs=opts.latency_runs, window=window,
                              channels=ctx.deploy.config.in_channels)
    for name in paths:
        candidates[name]["latency"] = latency[name]
        ctx.say(f"{name}: {latency[name]['median_ms']:.3f} ms beside fp32's {latency['fp32']['median_ms']:.3f} ms "
                "(timed to choose between the candidates)")
    passing = [n for n in candidates if candidates[n]["meets"]]
    report = {"converter": version, "graph_form": "mobile (export.mobile.to_mobile)", "float_ate": float_ates,
              "ate_description": {b: getattr(fn, "description", "caller-supplied ate_fn") for b, fn in ate_fns.items()},
              "fp32_latency": latency.get("fp32"), "candidates": candidates,
              "static_calibration_windows": min(len(calib), STATIC_CALIB_WINDOWS),
              "criterion": {"ate_change_pct_max": ATE_LIMIT_PCT, "verify_ate_change_pct_max": INT8_ATE_CHANGE_PCT,
                            "two_sided": True,
                            "tensor_ceiling_fraction": INT8_SEARCH_MARGIN, "then": "fastest median latency"}}
    if not passing:
        raise CheckFailed("litert-int8: neither int8 candidate meets the criterion (" + "; ".join(
            f"{n}: {c['why_not']}" for n, c in candidates.items()) + ")", quantization=report)
    chosen = min(passing, key=lambda n: candidates[n]["latency"]["median_ms"])
    report["chosen"] = chosen
    atomic_write(ctx.path("litert-int8"), lambda tmp: shutil.copyfile(paths[chosen], tmp))
    basis = np.concatenate([calib] + ([x] if len(x) else []))
    check, tolerance = measured_tolerance(ctx, basis, held_seqs, candidates[chosen]["ate_change_pct"], "litert-int8")
    floats = candidates[chosen].get("float_layers")
    label = f"{chosen} ({len(floats)} layer(s) in float)" if floats else chosen
    return {"check": check, "tolerance": tolerance, "runtime_version": version, "quantization": report,
            "_detail": f"{label}, ATE {candidates[chosen]['ate_change_pct']:+.2f} %, "
                       f"{candidates[chosen]['latency']['median_ms']:.3f} ms"}
