"""Latency of every exported artifact beside R-ResNet and the unfused training form, and the MAC rate.

    python benchmarks/bench_latency.py [--artifacts artifacts] [--runs 200] [--rounds 9]

Prints, measured in one run on this machine: median latency (ms) at batch 1 and 64 with one and two
threads for each artifact of a deploy/export folder (run `tinyio-export deploy` first), for R-ResNet and
for the training-form TinyIO (three branches + BN, not fused) exported to ONNX the same way, each as a
ratio to R-ResNet; file sizes; the targets' ratios, each also per round (paired: both models timed in the
same round, so load drifting over the run cancels) as median [min, max]; and the deploy model's achieved
multiply-accumulate rate against this CPU's peak (nominal AVX-512 FMA peak, and a measured large-SGEMM
rate). Not a test: figures, no asserts.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tinyio_export.pipeline import median_latency_ms as median_ms

ROUNDS = 9  # interleaved measurement rounds per (threads, batch), default of --rounds


def ort_runner(path: Path, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    return lambda x: sess.run(None, {name: x})[0]


def torch_runner(path: Path, threads: int, lite: bool):
    import torch

    torch.set_num_threads(threads)
    if lite:
        from torch.jit.mobile import _load_for_lite_interpreter

        module = _load_for_lite_interpreter(str(path))
    else:
        module = torch.jit.load(str(path)).eval()

    def run(x):
        with torch.no_grad():
            return module(torch.from_numpy(x))

    return run


def export_reference_models(workdir: Path, checkpoint: str | None) -> dict[str, Path]:
    """R-ResNet (deploy form, BN folded) and TinyIO's unfused training form, through the same ONNX exporter
    (the same CPU graph form as the export's onnx file); and the deploy model in the plain graph form (as torch
    traces it), to show what the graph form buys. Each in its own folder of `workdir`, under the file name the
    exporter gives its architecture (rresnet.onnx, tinyio.onnx)."""
    import torch

    from tinyio_export import RResNet, load_checkpoint, reparameterize
    from tinyio_export.export.formats import artifact_path
    from tinyio_export.export.onnx import export_onnx
    from tinyio_export.onnx_file import build_metadata

    torch.manual_seed(0)
    probe = np.random.default_rng(0).normal(size=(8, 6, 200)).astype(np.float32)
    trained = load_checkpoint(checkpoint).model.eval()
    out = {}
    for name, model, form in (("r-resnet (deploy form)", reparameterize(RResNet().eval()), "cpu"),
                              ("tinyio train form (unfused)", trained, "cpu"),
                              ("tinyio deploy, plain graph", reparameterize(trained), "plain")):
        folder = workdir / name.replace(" ", "_").replace(",", "").replace("(", "").replace(")", "")
        folder.mkdir()
        path = folder / artifact_path("onnx", model.config.arch)
        export_onnx(model, path, build_metadata(model.config, None), probe, workdir, graph_form=form)
        out[name] = path
    return out


def cpu_description() -> dict:
    info = {"cpu": "unknown", "mhz": None, "cores": os.cpu_count(), "avx512": False}
    try:
        text = Path("/proc/cpuinfo").read_text()
        for line in text.splitlines():
            if line.startswith("model name") and info["cpu"] == "unknown":
                info["cpu"] = line.split(":", 1)[1].strip()
            if line.startswith("cpu MHz") and info["mhz"] is None:
                info["mhz"] = float(line.split(":", 1)[1])
        info["avx512"] = " avx512f" in text
    except OSError:
        pass
    return info


def sgemm_gmacs(threads: int) -> float:
    """Measured MAC rate of a large float32 matrix product through torch (oneDNN/MKL) on `threads` threads."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    for _ in range(2):
        a @ b
    t0 = time.perf_counter()
    reps = 5
    for _ in range(reps):
        a @ b
    return 2048**3 * reps / (time.perf_counter() - t0) / 1e9


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--artifacts", default="artifacts", help="a deploy/export output folder (with manifest.json)")
    parser.add_argument("--runs", type=int, default=200,
                        help="runs per model at batch 1, over all rounds (default 200)")
    parser.add_argument("--rounds", type=int, default=ROUNDS, help=f"interleaved rounds (default {ROUNDS})")
    parser.add_argument("--checkpoint", default=None,
                        help="trained checkpoint for the unfused and plain-graph rows (default: the bundled one)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    directory = Path(args.artifacts)
    manifest_path = directory / "manifest.json"
    if not manifest_path.is_file():
        print(
            f"bench_latency: {manifest_path} not found; run `tinyio-export deploy --out {directory}` first",
            file=sys.stderr,
        )
        return 2
    manifest = json.loads(manifest_path.read_text())
    cpu = cpu_description()
    print(f"machine: {cpu['cpu']}, {cpu['cores']} cores, {cpu['mhz']} MHz, AVX-512: {cpu['avx512']}", flush=True)

    candidates = [(e["name"], directory / e["path"], e["runtime"], e.get("batch")) for e in manifest["artifacts"]]
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in export_reference_models(Path(tmp), args.checkpoint).items():
            candidates.append((name, path, "onnxruntime", "dynamic"))
        rows = []
        for threads in (1, 2):
            runners = {}
            for name, path, runtime, batch in candidates:
                if runtime == "onnxruntime":
                    runners[name] = (ort_runner(path, threads), batch, runtime, path)
                elif runtime in ("torch.jit", "torch.lite"):
                    runners[name] = (torch_runner(path, threads, lite=runtime == "torch.lite"), batch, runtime, path)
            for b in (1, 64):
                x = np.random.default_rng(1).normal(size=(b, 6, 200)).astype(np.float32)
                x[:, 5] += 9.81
                eligible = {n: r for n, r in runners.items() if not (b > 1 and r[1] == 1)}
                samples: dict[str, list[float]] = {n: [] for n in eligible}
                runs = args.runs if b == 1 else max(10, args.runs // 10)
                # interleaved rounds: on a shared VM, load changes over a run; every artifact sees the same
                for _ in range(args.rounds):
                    for n, (run, *_rest) in eligible.items():
                        samples[n].append(median_ms(run, x, max(1, runs // args.rounds), warmup=2))
                for n, (_run, _batch, runtime, path) in eligible.items():
                    ms = float(np.median(samples[n]))
                    rows.append({"artifact": n, "runtime": runtime, "threads": threads, "batch": b, "ms": ms,
                                 "rounds_ms": samples[n], "size_mb": path.stat().st_size / 2**20})
                    print(f"  {n:30s} threads {threads} batch {b:3d}: {ms:8.3f} ms", flush=True)
    base = {(r["threads"], r["batch"]): r["ms"] for r in rows if r["artifact"].startswith("r-resnet")}
    fp32 = {(r["threads"], r["batch"]): r["ms"] for r in rows if r["artifact"] == "onnx"}
    print("\nlatency (ms, median) and ratio to R-ResNet at the same threads and batch")
    print(
        f"{'artifact':30s} {'size MB':>8s} {'1t b1':>9s} {'1t b64':>9s} {'2t b1':>9s} {'2t b64':>9s} "
        f"{'ratio 1t b1':>12s}"
    )
    for name in dict.fromkeys(r["artifact"] for r in rows):
        mine = {(r["threads"], r["batch"]): r for r in rows if r["artifact"] == name}
        cells = [f"{mine[k]['ms']:9.3f}" if k in mine else f"{'-':>9s}" for k in ((1, 1), (1, 64), (2, 1), (2, 64))]
        ratio = mine[(1, 1)]["ms"] / base[(1, 1)] if (1, 1) in mine and (1, 1) in base else float("nan")
        size = next(iter(mine.values()))["size_mb"]
        print(f"{name:30s} {size:8.2f} {' '.join(cells)} {ratio:12.3f}")

    ms = {(r["artifact"], r["threads"], r["batch"]): r["ms"] for r in rows}
    per_round = {(r["artifact"], r["threads"], r["batch"]): np.asarray(r["rounds_ms"]) for r in rows}
    size = {r["artifact"]: r["size_mb"] for r in rows}
    print("\ntargets (one thread; ratios of median latencies measured above)")
    checks = [("deploy fp32 / unfused training form <= 0.7", "onnx", "tinyio train form (unfused)", 0.7),
              ("deploy fp32 / R-ResNet <= 0.8", "onnx", "r-resnet (deploy form)", 0.8),
              ("int8 / deploy fp32 <= 0.5", "int8", "onnx", 0.5)]
    for label, num, den, limit in checks:
        cells = []
        for b in (1, 64):
            if (num, 1, b) in ms and (den, 1, b) in ms:
                r = ms[(num, 1, b)] / ms[(den, 1, b)]
                paired = per_round[(num, 1, b)] / per_round[(den, 1, b)]
                cells.append(f"batch {b}: {r:.2f} ({'met' if r <= limit else 'missed'}; per round "
                             f"{np.median(paired):.2f} [{paired.min():.2f}, {paired.max():.2f}])")
        print(f"  {label:45s} " + ", ".join(cells))
    if "int8" in size and "onnx" in size:
        r = size["int8"] / size["onnx"]
        print(f"  {'int8 / deploy fp32 file size <= 0.3':45s} {r:.2f} ({'met' if r <= 0.3 else 'missed'})")

    from tinyio_export import TinyIO, reparameterize
    from tinyio_export.profile import profile_model

    macs = profile_model(reparameterize(TinyIO().eval())).macs
    nominal = (
        cpu["cores"] * (cpu["mhz"] or 0) * 1e6 * (32 if cpu["avx512"] else 16) / 1e9
    )  # 2 FMA units x 16 (or 8) fp32 lanes
    print(f"\nMAC rate of the deploy model ({macs:,} MACs per window), fp32 ONNX Runtime:")
    for threads in (1, 2):
        gemm = sgemm_gmacs(threads)
        for b in (1, 64):
            if (threads, b) not in fp32:
                continue
            rate = macs * b / (fp32[(threads, b)] / 1e3) / 1e9
            peak = nominal * threads / cpu["cores"]
            print(
                f"  threads {threads} batch {b:3d}: {rate:6.2f} GMAC/s = {100 * rate / peak:5.1f} % of nominal peak "
                f"({peak:.0f} GMAC/s: {threads} core(s) x {cpu['mhz']:.0f} MHz x "
                f"{32 if cpu['avx512'] else 16} MAC/cycle), "
                f"{100 * rate / gemm:5.1f} % of a measured 2048^3 SGEMM ({gemm:.0f} GMAC/s)"
            )
    if args.json:
        print(json.dumps({"machine": cpu, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
