"""Every installed phone runtime and precision side by side, in one interleaved run, beside R-ResNet.

    python benchmarks/bench_runtimes.py [--artifacts artifacts] [--rounds 7] [--runs 60] [--json]

For each artifact of an export folder (`tinyio-export deploy` or `export` first; every row of FORMATS that was
written, in its own runtime through `tinyio_export.util.runners`) and for R-ResNet exported the same way (random
weights: timing only), measured on this machine, one thread:

* latency at batch 1 and per window at the reckoner's batched chunk (`DeadReckoner(max_batch=...)`), medians of
  interleaved rounds (every model timed in every round, so load drifting over the run cancels);
* size, and memory: the RSS growth of a fresh process that loads the file and runs one chunk;
* max |dv| on the export's reference inputs, and the mean ATE change on held-out sequences against the checkpoint;
* real-time factor: seconds of data per window step over the batch-1 latency;
* which to pick per precision (the fastest at batch 1), the issue's targets as ratios on the best runtime for each
  precision, and each model's floor on this machine: max(weight bytes / measured bandwidth, MACs / measured peak).

Not a test: figures, no asserts. A file the machine cannot run (Core ML off macOS) is listed as not run.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHUNK = 32  # the reckoner's default max_batch (windows per ONNX Runtime call when a push completes several)
STEP_SECONDS = 10 / 200  # one window step of the bundled model: 10 frames at 200 Hz
# the targets, on the best runtime for each precision: (label, numerator, denominator, limit)
TARGETS = (("TinyIO fp32 <= 0.8 x R-ResNet fp32", ("tinyio", "fp32"), ("r-resnet", "fp32"), 0.8),
           ("TinyIO int8 <= 0.5 x TinyIO fp32", ("tinyio", "int8"), ("tinyio", "fp32"), 0.5),
           ("TinyIO int8 <= 0.8 x R-ResNet int8", ("tinyio", "int8"), ("r-resnet", "int8"), 0.8))


def memory_growth_mb(entry: dict, directory: Path, window: int) -> float | None:
    """RSS growth (MB) of a fresh process that loads the artifact in its runtime and runs one chunk."""
    code = f"""
import json, sys
import numpy as np
def rss():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
from tinyio_export.util.runners import load_runner
x = np.zeros(({CHUNK}, 6, {window}), np.float32)
before = rss()
run = load_runner(json.loads(sys.argv[1]), sys.argv[2])
run(x)
print(rss() - before)
"""
    done = subprocess.run([sys.executable, "-c", code, json.dumps(entry), str(directory)], capture_output=True,
                          text=True, timeout=600)
    try:
        return float(done.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return None


def bandwidth_gbs() -> float:
    """Measured read bandwidth: a sum over a 256 MB float32 array (best of 5)."""
    a = np.ones(64 * 2**20, np.float32)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        float(a.sum())
        best = min(best, time.perf_counter() - t0)
    return a.nbytes / best / 1e9


def peak_gmacs() -> float:
    """Measured MAC rate of a large float32 matrix product on one thread (torch: oneDNN/MKL)."""
    import torch

    torch.set_num_threads(1)
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    a @ b
    t0 = time.perf_counter()
    for _ in range(5):
        a @ b
    return 1024**3 * 5 / (time.perf_counter() - t0) / 1e9


def rresnet_exports(workdir: Path, calib: np.ndarray) -> tuple[Path, dict]:
    """R-ResNet (random weights, randomized BN statistics) exported to every fp32 format, and for timing an ORT int8
    (QDQ, MinMax) and, with the litert extra, a LiteRT dynamic-range int8, neither searched: the searches' ATE
    criterion means nothing for random weights."""
    import torch

    from tinyio_export import RResNet, save_checkpoint
    from tinyio_export.export import export_artifacts
    from tinyio_export.export.formats import FORMATS, artifact_path, slot
    from tinyio_export.quantize import pre_process, quantize_qdq

    torch.manual_seed(0)
    model = RResNet().eval()
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm1d):
            module.running_mean.uniform_(-0.1, 0.1)
            module.running_var.uniform_(0.5, 1.5)
    ckpt = save_checkpoint(workdir / "rresnet.pt", model)
    fp32 = [name for name, f in FORMATS.items() if f.precision == "fp32"]
    out = workdir / "rresnet"
    manifest = export_artifacts(ckpt, out, formats=fp32, progress=False)
    int8 = out / artifact_path("int8", "r-resnet")
    quantize_qdq(pre_process(out / artifact_path("onnx", "r-resnet"), workdir / "rresnet_pre.onnx"), int8, calib,
                 activation_type="QUInt8", method="MinMax")
    manifest["artifacts"].append({"name": "int8", **slot("int8", "r-resnet"), "size_bytes": int8.stat().st_size,
                                  "note": "QDQ MinMax, no search (timing only)"})
    tflite = out / artifact_path("litert", "r-resnet")
    if tflite.exists():
        from tinyio_export.quantize.tflite import quantize_dynamic

        dynamic = out / artifact_path("litert-int8", "r-resnet")
        dynamic.write_bytes(quantize_dynamic(tflite.read_bytes()))
        manifest["artifacts"].append({"name": "litert-int8", **slot("litert-int8", "r-resnet"),
                                      "size_bytes": dynamic.stat().st_size,
                                      "note": "dynamic-range int8, every layer, no search (timing only)"})
    return out, manifest


def interleaved(runners: dict, batch: int, window: int, rounds: int, runs: int) -> dict[str, float]:
    """Median latency (ms per call) of each runner at `batch`, over interleaved rounds."""
    x = np.random.default_rng(0).normal(size=(batch, 6, window)).astype(np.float32)
    for run in runners.values():  # warm-up
        run(x)
    samples: dict[str, list[float]] = {name: [] for name in runners}
    for _ in range(rounds):
        for name, run in runners.items():
            times = []
            for _ in range(max(1, runs // rounds)):
                t0 = time.perf_counter()
                run(x)
                times.append(time.perf_counter() - t0)
            samples[name].append(float(np.median(times)) * 1e3)
    return {name: float(np.median(v)) for name, v in samples.items()}


def trajectory_change(runners: dict, checkpoint: str | None, window: int) -> dict[str, float]:
    """Mean ATE change (%) of each runner against the checkpoint on the bundled held-out sequences (60 s each)."""
    from tinyio_export.checkpoint import load_checkpoint
    from tinyio_export.data.bundled import bundled_sequences_dir
    from tinyio_export.data.check_windows import crop_sequences
    from tinyio_export.evaluate import evaluate_sequences, torch_predictor
    from tinyio_export.util.errors import change_pct
    from tinyio_runtime.ronin import load_sequences

    seqs = [c for s in load_sequences(bundled_sequences_dir("heldout")) for c in crop_sequences([s], 60.0, window)]
    ref = evaluate_sequences(torch_predictor(load_checkpoint(checkpoint).model), seqs, window, 10)["mean"]["ate"]
    return {name: change_pct(evaluate_sequences(run, seqs, window, 10)["mean"]["ate"], ref)
            for name, run in runners.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--artifacts", default="artifacts", help="an export folder of the TinyIO checkpoint")
    parser.add_argument("--checkpoint", default=None, help="the checkpoint it was exported from (default: bundled)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--runs", type=int, default=60, help="calls per model and batch size over all rounds")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    import torch

    from tinyio_export import RResNet, load_checkpoint, reparameterize
    from tinyio_export.export.manifest import load_reference
    from tinyio_export.profile import profile_model
    from tinyio_export.util.runners import load_runner
    from tinyio_export.verify import read_manifest

    torch.set_num_threads(1)
    directory = Path(args.artifacts)
    manifest = read_manifest(directory)
    window = int(manifest["source_checkpoint"]["config"]["window"])
    x_ref, y_ref = load_reference(directory)
    models: dict[str, tuple[str, dict, Path]] = {}  # label -> (model, entry, folder)
    for entry in manifest["artifacts"]:
        models[f"tinyio {entry['name']}"] = ("tinyio", entry, directory)
    with tempfile.TemporaryDirectory() as tmp:
        rdir, rmanifest = rresnet_exports(Path(tmp), x_ref[:32])
        for entry in rmanifest["artifacts"]:
            models[f"r-resnet {entry['name']}"] = ("r-resnet", entry, rdir)
        runners, skipped = {}, {}
        for label, (_, entry, folder) in models.items():
            try:
                runners[label] = load_runner(entry, folder)
            except Exception as exc:  # e.g. Core ML off macOS: listed, not timed
                skipped[label] = str(exc).splitlines()[0][:120]
        print(f"timing {len(runners)} models, {args.rounds} interleaved rounds, one thread", file=sys.stderr)
        b1 = interleaved(runners, 1, window, args.rounds, args.runs)
        chunk = {k: v / CHUNK for k, v in interleaved(runners, CHUNK, window, args.rounds, args.runs // 4).items()}
        memory = {label: memory_growth_mb(models[label][1], models[label][2], window) for label in runners}
        tinyio_runners = {k: v for k, v in runners.items() if k.startswith("tinyio")}
        dv = {k: float(np.abs(run(x_ref) - y_ref).max()) for k, run in tinyio_runners.items()}
        ate = trajectory_change(tinyio_runners, args.checkpoint, window)

    macs = {"tinyio": profile_model(load_checkpoint(args.checkpoint).deploy_model()).macs,
            "r-resnet": profile_model(reparameterize(RResNet().eval())).macs}
    bw, peak = bandwidth_gbs(), peak_gmacs()
    rows = []
    for label in runners:
        arch, entry, folder = models[label]
        size = entry.get("size_bytes") or (folder / entry["path"]).stat().st_size
        floor_ms = max(size / (bw * 1e9), macs[arch] / (peak * 1e9)) * 1e3
        rows.append({"model": label, "arch": arch, "format": entry["name"], "runtime": entry["runtime"],
                     "precision": entry["precision"], "size_mb": size / 2**20, "batch1_ms": b1[label],
                     "chunk_ms_per_window": chunk[label], "rss_growth_mb": memory[label], "max_dv": dv.get(label),
                     "ate_change_pct": ate.get(label), "realtime_factor": STEP_SECONDS / (b1[label] / 1e3),
                     "floor_ms": floor_ms})
    best = {}
    for r in rows:
        key = (r["arch"], r["precision"])
        if key not in best or r["batch1_ms"] < best[key]["batch1_ms"]:
            best[key] = r
    targets = []
    for label, num, den, limit in TARGETS:
        if num in best and den in best:
            a, b = best[num], best[den]
            ratio = a["batch1_ms"] / b["batch1_ms"]
            targets.append({"target": label, "ratio": ratio, "limit": limit, "met": ratio <= limit,
                            "floor_ratio": a["floor_ms"] / b["floor_ms"], "numerator": a["model"],
                            "denominator": b["model"]})
    result = {"rows": rows, "skipped": skipped, "best": {f"{k[0]} {k[1]}": v["model"] for k, v in best.items()},
              "targets": targets, "bandwidth_gbs": bw, "peak_gmacs_1thread": peak, "macs": macs, "chunk": CHUNK,
              "rounds": args.rounds, "cpu_count": os.cpu_count()}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"\none thread; batch 1 and per window at a chunk of {CHUNK}; medians of {args.rounds} interleaved rounds")
    print(f"{'model':28s} {'runtime':12s} {'prec':5s} {'MB':>6s} {'b1 ms':>7s} {'chunk ms/w':>10s} {'RSS+ MB':>8s} "
          f"{'max|dv|':>8s} {'dATE %':>7s} {'RT x':>6s} {'floor ms':>8s}")
    for r in rows:
        dvs = f"{r['max_dv']:.1e}" if r["max_dv"] is not None else "-"
        ates = f"{r['ate_change_pct']:+.2f}" if r["ate_change_pct"] is not None else "-"
        mem = f"{r['rss_growth_mb']:.1f}" if r["rss_growth_mb"] is not None else "-"
        print(f"{r['model']:28s} {r['runtime']:12s} {r['precision']:5s} {r['size_mb']:6.2f} {r['batch1_ms']:7.3f} "
              f"{r['chunk_ms_per_window']:10.3f} {mem:>8s} {dvs:>8s} {ates:>7s} {r['realtime_factor']:6.0f} "
              f"{r['floor_ms']:8.3f}")
    for label, why in skipped.items():
        print(f"{label:28s} not run: {why}")
    print(f"\nmachine: read bandwidth {bw:.1f} GB/s, one-thread SGEMM {peak:.1f} GMAC/s; MACs per window: "
          f"TinyIO {macs['tinyio']:,}, R-ResNet {macs['r-resnet']:,}")
    print("pick (fastest at batch 1): " + ", ".join(f"{k}: {v}" for k, v in result["best"].items()))
    for t in targets:
        print(f"{t['target']:38s} {t['ratio']:.2f} ({'met' if t['met'] else 'missed'}; floor ratio "
              f"{t['floor_ratio']:.2f}; {t['numerator']} / {t['denominator']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
