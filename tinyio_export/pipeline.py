"""The deploy job: checkpoint -> fused model -> every phone artifact -> verified -> replayed -> report.

    tinyio-export deploy [CKPT] [--out DIR] [--data DIR] [--formats ...] [--json]

Each step is shown with its time. With no arguments it uses the bundled checkpoint and the bundled
synthetic sequences (held-out split for checks and replay, calibration split for int8).
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tinyio_runtime import DeadReckoner
from tinyio_runtime.io import read_recording
from tinyio_runtime.replay import replay
from tinyio_runtime.ronin import list_sequences, load_sequences

from .budget import load_budget, paper_notes
from .checkpoint import load_checkpoint
from .console import captured, step
from .data.bundled import bundled_sequences_dir
from .data.check_windows import crop_sequences
from .evaluate import predict_trajectory, torch_predictor
from .export import export_artifacts
from .nets import RResNet
from .profile import profile_model
from .report import plot_cdf, plot_int8_layers, plot_trajectory, write_report
from .util.runners import cannot_run_here, load_runner
from .util.timing import interleaved_times
from .verify import verify
from .writes import guarded_output


def machine_description() -> dict[str, Any]:
    """CPU model, core count and library versions, for tables measured on this machine."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import onnxruntime
    import torch

    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "torch": str(torch.__version__),
            "onnxruntime": onnxruntime.__version__, "platform": platform.platform()}


RECKONER_CHUNK = 32  # tinyio_runtime.DeadReckoner's default max_batch
REFERENCE_RUNNER = "train form (torch)"


def median_latency_ms(run, x: np.ndarray, runs: int = 30, warmup: int = 3) -> float:
    """Median wall time of run(x) in milliseconds."""
    for _ in range(warmup):
        run(x)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        run(x)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def interleaved_latency_ms(runners: dict[str, Any], x: np.ndarray, rounds: int = 5, runs: int = 10,
                           warmup: int = 10) -> dict[str, float]:
    """Median latency (ms) of each runner on `x`, measured in interleaved rounds (`util.timing`)."""
    calls = {name: (lambda run=run: run(x)) for name, run in runners.items()}
    samples = interleaved_times(calls, rounds=rounds, runs_per_round=runs, warmup=warmup)
    return {name: 1e3 * float(np.median(t)) for name, t in samples.items()}


def _crop_recording(rec: Any, seconds: float) -> Any:
    from dataclasses import replace

    n = int(np.searchsorted(rec.t, rec.t[0] + seconds))
    gt_n = int(np.searchsorted(rec.gt_t, rec.t[0] + seconds)) if rec.gt_t is not None else None
    return replace(rec, t=rec.t[:n], gyro=rec.gyro[:n], accel=rec.accel[:n], game_rv=rec.game_rv[:n],
                   gt_t=None if gt_n is None else rec.gt_t[:gt_n], gt_xy=None if gt_n is None else rec.gt_xy[:gt_n])


def replay_artifacts(artifact_dir: Path, entries: Sequence[dict], sequence_dirs: Sequence[Path],
                     seconds: float) -> dict[str, dict[str, Any]]:
    """Stream the first `seconds` of each sequence through tinyio_runtime's DeadReckoner, per ONNX Runtime artifact."""

    recordings = [_crop_recording(read_recording(d), seconds) for d in sequence_dirs]
    out = {}
    for entry in entries:
        if entry.get("runtime") != "onnxruntime":
            continue
        per_seq, elapsed, duration, trajectories = [], 0.0, 0.0, {}
        for rec in recordings:
            reckoner = DeadReckoner(artifact_dir / entry["path"], threads=1, rotor=rec.rotor)
            result = replay(reckoner, rec)
            if result is None or result.metrics is None:
                continue
            per_seq.append({"sequence": rec.name, **{k: result.metrics[k] for k in ("ate", "rte", "pde")}})
            elapsed += result.elapsed_s
            duration += result.duration_s
            trajectories[rec.name] = (result.t_est, result.pos)
        out[entry["name"]] = {
            "sequences": per_seq, "realtime_factor": duration / elapsed if elapsed > 0 else None,
            "mean": {k: float(np.mean([s[k] for s in per_seq])) for k in ("ate", "rte", "pde")} if per_seq else {},
            "seconds_streamed": duration, "trajectories": trajectories,
        }
    return out


def budget_table(train_profile: dict | None, deploy_profile: dict, rresnet_profile: dict, budget: Any,
                 rresnet_budget: Any) -> list[dict]:
    """Our TinyIO, TinyIO_deploy and R-ResNet figures beside the paper's Table I (no train row for a
    checkpoint that is already in deploy form)."""
    rows = (
        [{"model": "TinyIO (train form)", "ours": train_profile, "paper": budget.paper.get("train")}]
        if train_profile
        else []
    )
    return rows + [
        {"model": "TinyIO_deploy", "ours": deploy_profile, "paper": budget.paper.get("deploy")},
        {"model": "R-ResNet", "ours": rresnet_profile, "paper": rresnet_budget.paper.get("train")},
    ]


def deploy(
    checkpoint: str | os.PathLike | None = None, out_dir: str | os.PathLike = "artifacts", *,
    data: str | os.PathLike | None = None, calib: str | os.PathLike | None = None, formats: Sequence[str] | None = None,
    force: bool = False, replay_seconds: float = 20.0, check_seconds: float = 60.0, window: int | None = None,
) -> dict[str, Any]:
    """Run the whole deploy job; returns the report dict (also written as report.md / report.html in out_dir).

    `window`: the window length of a checkpoint without our config (see `load_checkpoint`).

    `check_seconds` of each held-out sequence feed int8's ATE criterion, verify's trajectory check and the
    plots; `replay_seconds` of each are streamed through tinyio_runtime per ONNX Runtime artifact.

    Raises CheckpointError / BudgetError / ExportInputError / VerifyInputError / FileExistsError for unusable
    input, OutputError for an output that cannot be written; check failures are in the report (`passed`,
    `failures`).
    """

    out = Path(out_dir)
    with guarded_output(out, directory=True):  # the export inside re-enters this lock; reports are written after it
        if out.exists() and any(out.iterdir()) and not force:
            raise FileExistsError(17, "output folder exists and is not empty (pass --force to replace it)", str(out))
        return _deploy(checkpoint, out, data=data, calib=calib, formats=formats, replay_seconds=replay_seconds,
                       check_seconds=check_seconds, window=window)


def _deploy(checkpoint: Any, out: Path, *, data: Any, calib: Any, formats: Sequence[str] | None,
            replay_seconds: float, check_seconds: float, window: int | None) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)  # the fastest on a shared 2-core CPU, and what a phone's inference thread is
    steps: list[dict] = []
    started = time.perf_counter()

    def done(note: dict, name: str) -> None:
        steps.append({"name": name, "seconds": note["seconds"]})

    with step("load checkpoint") as note:
        ckpt = load_checkpoint(checkpoint, window=window)
        note["detail"] = f"{ckpt.path.name}, {ckpt.config.arch}, {ckpt.form} form"
    done(note, "load checkpoint")

    with step("fuse RepBlocks and fold BatchNorm; profile") as note:
        deploy_model = ckpt.deploy_model()
        train_profile = profile_model(ckpt.model).as_dict() if ckpt.form == "train" else None
        deploy_profile = profile_model(deploy_model).as_dict()
        rresnet_profile = profile_model(RResNet().eval()).as_dict()
        budget, rresnet_budget = load_budget(arch=ckpt.config.arch), load_budget(arch="r-resnet")
        note["detail"] = f"{deploy_profile['params']:,} params, {deploy_profile['flops'] / 1e6:.2f} M FLOPs"
    done(note, "fuse and fold")

    heldout = Path(data) if data else bundled_sequences_dir("heldout")
    # Every held-out sequence, each cut to its first `check_seconds`: the CDFs need them all.
    check_sequences = [crop for seq in load_sequences(heldout)
                       for crop in crop_sequences([seq], check_seconds, ckpt.config.window)]
    with step("export every format (int8 calibrated and quantized inside)") as note:
        # the export's own int8 criterion (no ate_fn of deploy's): `deploy` and `export` write the same int8 file
        manifest = export_artifacts(ckpt, out, formats=formats, calib_dir=calib, heldout_dir=heldout, force=True,
                                    latency_runs=100)
        note["detail"] = f"{len(manifest['artifacts'])} artifacts, {len(manifest.get('failed', []))} failed"
    done(note, "export + quantize")

    with step("verify every artifact (tensors, trajectories, budget)") as note, captured("verify"):
        # one line per artifact checked (its progress); the runtimes' own logs (XNNPACK, LiteRT) captured
        # on the whole held-out sequences: the trajectory check crops the first `check_seconds` of each (the
        # check sequences) and an int8 file's 4 x that (verify_rules), what its criterion was judged on
        report = verify(ckpt, out, data=load_sequences(heldout),
                        trajectory_seconds=check_seconds * len(check_sequences),
                        threads=1, require=formats, progress=True)
        note["detail"] = "passed" if report.passed else f"{len(report.failures())} failures"
    done(note, "verify")

    sequence_dirs = list_sequences(heldout)
    with step("replay held-out sequences through tinyio_runtime (streaming)") as note:
        replays = replay_artifacts(out, manifest["artifacts"], sequence_dirs, replay_seconds)
        note["detail"] = (
            f"{len(replays)} ONNX Runtime artifacts x {len(sequence_dirs)} sequences x {replay_seconds:g} s"
        )
    done(note, "streaming replay")

    x1 = np.zeros((1, ckpt.config.in_channels, ckpt.config.window), np.float32)
    step_seconds = 10 / 200.0
    with step("latency, batch 1 and the reckoner's chunk, one thread") as note:
        ref_predict = torch_predictor(ckpt.model)
        runners = {e["name"]: load_runner(e, out) for e in manifest["artifacts"]
                   if cannot_run_here(e.get("runtime")) is None}  # Core ML runs on Apple platforms only
        latencies = interleaved_latency_ms({**runners, REFERENCE_RUNNER: ref_predict}, x1)
        ref_latency = latencies.pop(REFERENCE_RUNNER)
        # per window when a push completes several windows at once (DeadReckoner's max_batch)
        x_chunk = np.zeros((RECKONER_CHUNK, *x1.shape[1:]), np.float32)
        chunked = {name: ms / RECKONER_CHUNK
                   for name, ms in interleaved_latency_ms(runners, x_chunk, rounds=3, runs=3, warmup=2).items()}
        for name, ms in chunked.items():
            latencies[f"{name}@chunk"] = ms
    done(note, "latency")

    with step("report") as note:
        result = _assemble(ckpt, manifest, report, replays, latencies, ref_latency, step_seconds,
                           budget_table(train_profile, deploy_profile, rresnet_profile, budget, rresnet_budget),
                           steps)
        figures = _figures(out, report, check_sequences, ref_predict, manifest)
        note["detail"] = f"{sum(len(f) for f in figures.values())} plots"
    done(note, "report")
    result["total_seconds"] = time.perf_counter() - started
    result["files"] = write_report(result, out, figures)
    return result


def _verdict(res: Any) -> str:
    """pass / FAIL, with the checks that were not run named (a Core ML package's parity off macOS)."""
    if res is None or not res.passed:
        return "FAIL"
    return f"pass; not run: {', '.join(res.not_run)}" if res.not_run else "pass"


def _assemble(ckpt, manifest, report, replays, latencies, ref_latency, step_seconds, budget_rows, steps) -> dict:
    verify_by_name = {a.name: a for a in report.artifacts}
    rows = []
    for entry in manifest["artifacts"]:
        res = verify_by_name.get(entry["name"])
        tensors = res.check("tensors") if res else None
        traj = res.check("trajectories") if res else None
        mean = (traj.details.get("mean") if traj else None) or {}
        latency = latencies.get(entry["name"])
        replay_info = replays.get(entry["name"])
        rtf = replay_info["realtime_factor"] if replay_info else (step_seconds / (latency / 1e3) if latency else None)
        rows.append(
            {
                "name": entry["name"],
                "format": entry["format"],
                "path": entry["path"],
                "size_bytes": entry.get("size_bytes"),
                "precision": entry.get("precision"),
                "runtime": entry.get("runtime"),
                "max_abs_diff": (tensors.details.get("real_vs_fp32") or {}).get("max_abs") if tensors else None,
                "ate": mean.get("ate"),
                "rte": mean.get("rte"),
                "pde": mean.get("pde"),
                "ate_change_pct": traj.details.get("ate_change_pct") if traj else None,
                "latency_ms": latency,
                "chunk_ms_per_window": latencies.get(f"{entry['name']}@chunk"),
                "realtime_factor": rtf,
                "realtime_measured": bool(replay_info),
                "streaming": {k: v for k, v in (replay_info or {}).items() if k != "trajectories"},
                "verdict": _verdict(res),
            }
        )
    ref_mean = (report.reference.get("trajectory") or {}).get("mean") or {}
    passed = report.passed and not manifest.get("failed")
    failures = report.failures() + [f"export {f['name']}: {f['error']}" for f in manifest.get("failed", [])
                                    if not any(line.startswith(f["name"] + " ") for line in report.failures())]
    return {
        "passed": passed,
        "failures": failures,
        "checkpoint": {"path": str(ckpt.path), "sha256": ckpt.sha256},
        "machine": machine_description(),
        "artifacts": rows,
        "budget_table": budget_rows,
        "budget_check": report.budget.to_dict() if report.budget else None,
        "reference": {
            "path": ckpt.path.name,
            "size_bytes": ckpt.path.stat().st_size,
            "latency_ms": ref_latency,
            "realtime_factor": step_seconds / (ref_latency / 1e3),
            **{k: ref_mean.get(k) for k in ("ate", "rte", "pde")},
        },
        "skipped": manifest.get("skipped", []),
        "steps": steps,
        "summary": (
            f"Checkpoint {ckpt.path.name} (sha256 {ckpt.sha256[:12]}…), {len(rows)} artifacts. "
            f"max |Δv| and ΔATE are against the training-form model; ATE/RTE/PDE from verify's offline "
            f"RoNIN reconstruction on held-out sequences; real-time factor from streaming replay "
            f"through tinyio_runtime (ONNX Runtime artifacts) or step time / latency (others)."
        ),
        "pick": pick_per_precision(rows),
        "artifact_notes": "Fastest passing artifact per precision on this machine (latency column): "
                          + ("; ".join(f"{p}: {name}" for p, name in pick_per_precision(rows).items()) or "none")
                          + " (benchmarks/bench_runtimes.py measures them further, beside R-ResNet).",
        "budget_notes": " ".join(
            ["ratio: ours / the paper's figure; FLOPs thop-style, peak memory = weights + activation peak "
             "(docs/profiling.md)."] + paper_notes(ckpt.config.arch)
        ),
    }


def pick_per_precision(rows: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The fastest passing artifact (batch-1 latency) of each precision: which one to ship on this kind of CPU."""
    best: dict[str, Mapping[str, Any]] = {}
    for row in rows:
        if row.get("verdict") == "pass" and row.get("latency_ms") is not None:
            current = best.get(row["precision"])
            if current is None or row["latency_ms"] < current["latency_ms"]:
                best[row["precision"]] = row
    return {p: f"{r['name']} ({r['runtime']}, {r['latency_ms']:.2f} ms)" for p, r in sorted(best.items())}


def _figures(out: Path, report: Any, sequences: list, ref_predict, manifest: dict) -> dict[str, list[str]]:
    """Trajectory plots (offline RoNIN reconstruction on the checked crops), CDFs and the int8 layer plot."""
    figures: dict[str, list[str]] = {"Trajectories on held-out sequences": [], "CDF across sequences": [],
                                     "int8: per-layer error": []}
    by_name = {e["name"]: e for e in manifest["artifacts"]}
    predictors = {"trained (torch)": ref_predict}
    for name, label in (("onnx", "deploy (ONNX fp32)"), ("int8", "int8 (ONNX)")):
        if name in by_name:
            predictors[label] = load_runner(by_name[name], out)
    for seq in sequences:
        curves = {label: predict_trajectory(predict, seq) for label, predict in predictors.items()}
        name = f"trajectory_{seq.name}.png"
        plot_trajectory(out / name, f"{seq.name} (first {seq.ts[-1] - seq.ts[0]:.0f} s)", seq.gt_pos[:, :2], curves)
        figures["Trajectories on held-out sequences"].append(name)
    ref_seqs = (report.reference.get("trajectory") or {}).get("sequences", [])
    for metric in ("ate", "rte"):
        values = {"trained": [s[metric] for s in ref_seqs]} if ref_seqs else {}
        for art in report.artifacts:
            traj = art.check("trajectories")
            if traj and traj.details.get("sequences"):
                values[art.name] = [s[metric] for s in traj.details["sequences"]]
        name = f"cdf_{metric}.png"
        plot_cdf(out / name, metric.upper(), values)
        figures["CDF across sequences"].append(name)
    quant = (by_name.get("int8") or {}).get("quantization") or {}
    if quant.get("per_layer_errors"):
        plot_int8_layers(out / "int8_layers.png", quant["per_layer_errors"], quant.get("excluded_nodes", []))
        figures["int8: per-layer error"].append("int8_layers.png")
    return figures
