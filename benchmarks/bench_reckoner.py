#!/usr/bin/env python
"""Benchmark the streaming dead-reckoner: one hour of 200 Hz IMU data, one thread.

    python benchmarks/bench_reckoner.py [FP32.onnx [INT8.onnx ...]] [--minutes 60] [--mode push|push_many]
                                        [--chunk-seconds 1.0]

Defaults: ``artifacts/tinyio.onnx`` and ``artifacts/tinyio.int8.onnx``.  For
each model it prints

* the machine (CPU model, cores, load average),
* the model's plain ONNX Runtime latency per window (1 thread, random windows) at batch 1 and, for
  ``push_many``, at the batch the stream runs (the windows one chunk completes), measured in the same run,
* the stream: real-time factor (data seconds / wall seconds), cost per sample,
  ONNX Runtime time inside the stream, and the reckoner's own overhead
  (everything except ``session.run``: validation, resampling, rotation, ring
  buffer, integration, and the Python call of ``push`` per sample) as % of
  inference time,
* for ``--mode push_many`` (a phone handing over its sensor FIFO every ``--chunk-seconds``): how many
  windows each ONNX Runtime call ran (the reckoner batches the windows a call completes),
* RSS at start / middle / end of the stream (flat = no growth).

Data are synthetic (smooth phone motion + noise, 200 Hz with +-20 % timestamp
jitter): one minute generated before the stream and replayed with shifted
timestamps, so RSS reflects the reckoner and ONNX Runtime only.  Needs only
numpy + onnxruntime + tinyio_runtime (no torch).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "runtime"))

import onnxruntime as ort  # noqa: E402

from tinyio_runtime import DeadReckoner, load_session, read_model_info  # noqa: E402

DEFAULT_MODELS = [ROOT / "artifacts" / "tinyio.onnx", ROOT / "artifacts" / "tinyio.int8.onnx"]


def rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    try:
        import resource  # noqa: PLC0415 (POSIX only)

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # peak, as a fallback
    except ImportError:
        return float("nan")


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        avail = len(os.sched_getaffinity(0))
    except AttributeError:
        avail = os.cpu_count()
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"cpu": cpu, "logical_cpus": os.cpu_count(), "cpus_available": avail,
            "load_avg_1_5_15": [round(x, 2) for x in load] if load else None,
            "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "onnxruntime": ort.__version__}


def plain_latency(path, window: int, n: int = 2000, warmup: int = 100, batch: int = 1) -> dict:
    """ONNX Runtime alone: 1 thread, fresh random windows per call; times are per window."""
    s = load_session(path, threads=1)
    info = read_model_info(s)
    if info.batch is not None:
        batch = info.batch
    n = max(20, n // batch)
    warmup = max(5, warmup // batch)
    xs = np.random.default_rng(0).standard_normal((64, batch, 6, window)).astype(np.float32)
    xs[:, :, 5] += 9.81
    feed_name, out = info.input_name, [info.output_name]
    shape = (batch, 6, window)
    xs = np.broadcast_to(xs, (64,) + shape).copy() if shape[0] != 1 else xs
    for i in range(warmup):
        s.run(out, {feed_name: xs[i % 64]})
    ts = np.empty(n)
    for i in range(n):
        x = xs[i % 64]
        t0 = time.perf_counter()
        s.run(out, {feed_name: x})
        ts[i] = time.perf_counter() - t0
    ts /= batch
    return {"batch": batch, "mean_us": float(ts.mean() * 1e6), "median_us": float(np.median(ts) * 1e6),
            "p90_us": float(np.percentile(ts, 90) * 1e6)}


def minute_of_data(k: int, rate: float, rng) -> tuple:
    n = int(60 * rate)
    t = (k * 60.0) + np.arange(n) / rate
    t[1:] += rng.uniform(-0.2, 0.2, n - 1) / rate
    s = t
    yaw = 0.3 * np.sin(0.05 * s) + 0.02 * s
    roll = 0.2 * np.sin(1.7 * s)
    h_y, h_r = 0.5 * yaw, 0.5 * roll
    # q = yaw(z) * roll(x)
    q = np.stack([np.cos(h_y) * np.cos(h_r), np.cos(h_y) * np.sin(h_r), np.sin(h_y) * np.sin(h_r),
                  np.sin(h_y) * np.cos(h_r)], axis=1)
    g = np.stack([0.34 * np.cos(1.7 * s), np.zeros(n), np.full(n, 0.02)], axis=1) + rng.normal(0, 0.01, (n, 3))
    a = np.stack([0.8 * np.sin(11.3 * s), 0.5 * np.cos(5.6 * s), 9.81 + 1.5 * np.sin(11.3 * s + 1)], axis=1)
    a += rng.normal(0, 0.05, (n, 3))
    return t, g, a, q


def bench_stream(path, minutes: int, rate_in: float, mode: str, match_offline: bool = False,
                 chunk_seconds: float = 1.0) -> dict:
    rk = DeadReckoner(path, threads=1, match_offline=match_offline)
    # one minute of data, replayed with shifted timestamps: no new input allocations during the stream,
    # so the RSS readings show the reckoner's (and ONNX Runtime's) own memory
    t1, g, a, q = minute_of_data(0, rate_in, np.random.default_rng(1))
    gl, al, ql = g.tolist(), a.tolist(), q.tolist()
    rss = {"before": rss_mb()}
    per_minute = []
    wall = 0.0
    n_samples = 0
    n_est = 0
    for k in range(minutes):
        t = t1 + 60.0 * k
        n_samples += t.shape[0]
        if mode == "push":
            tl = t.tolist()
            push = rk.push
            t0 = time.perf_counter()
            for i in range(len(tl)):
                n_est += push(tl[i], gl[i], al[i], ql[i]).shape[0]
            wall += time.perf_counter() - t0
        else:
            c = max(1, int(round(chunk_seconds * rate_in)))
            t0 = time.perf_counter()
            for i in range(0, t.shape[0], c):  # the phone's sensor FIFO, handed over every chunk_seconds
                n_est += rk.push_many(t[i:i + c], g[i:i + c], a[i:i + c], q[i:i + c]).shape[0]
            wall += time.perf_counter() - t0
        per_minute.append(rss_mb())
    rss["start"] = per_minute[0]  # after the first minute (buffers, ORT arena warmed up)
    rss["middle"] = per_minute[(len(per_minute) - 1) // 2]
    rss["end"] = per_minute[-1]
    rss["max_minus_start"] = max(per_minute) - per_minute[0]
    rss["second_half_growth"] = per_minute[-1] - rss["middle"]
    st = rk.stats
    inf = st.inference_seconds
    return {"mode": mode, "chunk_seconds": chunk_seconds if mode == "push_many" else None,
            "data_seconds": minutes * 60.0, "samples": n_samples, "estimates": n_est,
            "inferences": st.inferences, "inference_calls": st.inference_calls,
            "windows_per_call": st.inferences / max(st.inference_calls, 1), "batches_windows": rk.batches_windows,
            "wall_s": wall, "realtime_factor": minutes * 60.0 / wall,
            "us_per_sample": wall / n_samples * 1e6, "ort_in_stream_s": inf,
            "ort_in_stream_us_per_inference": inf / max(st.inferences, 1) * 1e6,
            "overhead_s": wall - inf, "overhead_pct_of_inference": 100.0 * (wall - inf) / inf if inf else None,
            "overhead_us_per_sample": (wall - inf) / n_samples * 1e6,
            "rss_mb": rss, "dropped": st.dropped, "final_position": rk.position.tolist()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="*", help="ONNX models (default: artifacts/tinyio.onnx artifacts/tinyio.int8.onnx)")
    p.add_argument("--minutes", type=int, default=60, help="minutes of 200 Hz data to stream (default 60)")
    p.add_argument("--rate", type=float, default=200.0, help="input sample rate in Hz (default 200)")
    p.add_argument("--mode", choices=("push", "push_many"), default="push",
                   help="push one sample per call (default) or arrays of --chunk-seconds (a sensor FIFO)")
    p.add_argument("--chunk-seconds", type=float, default=1.0,
                   help="push_many: seconds of data per call (default 1.0)")
    p.add_argument("--match-offline", action="store_true",
                   help="stream with DeadReckoner(match_offline=True): inference as a batch of 2")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of text")
    args = p.parse_args(argv)
    models = [Path(m) for m in args.models] or DEFAULT_MODELS
    missing = [str(m) for m in models if not m.is_file()]
    if missing:
        print(f"bench_reckoner: model file(s) not found: {', '.join(missing)}", file=sys.stderr)
        return 2
    report = {"machine": machine(), "threads": 1, "minutes": args.minutes, "input_rate_hz": args.rate,
              "mode": args.mode, "match_offline": args.match_offline, "models": []}
    m = report["machine"]
    if not args.json:
        print(f"machine: {m['cpu']}; {m['logical_cpus']} logical CPUs ({m['cpus_available']} available); "
              f"load avg {m['load_avg_1_5_15']}; {m['platform']}")
        print(f"python {m['python']}, numpy {m['numpy']}, onnxruntime {m['onnxruntime']}; 1 thread; "
              f"{args.minutes} min of {args.rate:g} Hz data, mode={args.mode}"
              + (f" ({args.chunk_seconds:g} s chunks)" if args.mode == "push_many" else "")
              + (", match_offline (batch 2)" if args.match_offline else ""))
    for path in models:
        try:
            info = read_model_info(load_session(path))
        except ValueError as exc:
            print(f"bench_reckoner: {path}: {exc}", file=sys.stderr)
            return 2
        lat = plain_latency(path, info.window)
        res = bench_stream(path, args.minutes, args.rate, args.mode, args.match_offline, args.chunk_seconds)
        res["plain_latency"] = lat
        stream_batch = int(round(res["windows_per_call"]))
        lat_b = plain_latency(path, info.window, batch=stream_batch) if stream_batch > 1 else lat
        res["plain_latency_at_stream_batch"] = lat_b
        n_inf = res["inferences"]
        base = n_inf * lat_b["mean_us"] * 1e-6
        res["overhead_pct_vs_plain_latency"] = 100.0 * (res["wall_s"] - base) / base if base else None
        entry = {"model": str(path), "size_kb": path.stat().st_size / 1024, "window": info.window,
                 "step": info.step, "sample_rate_hz": info.sample_rate_hz, "batch": info.batch, **res}
        report["models"].append(entry)
        if not args.json:
            r = res["rss_mb"]
            print(f"\n{path} ({entry['size_kb']:.0f} KiB; window {info.window}, step {info.step}, "
                  f"{info.sample_rate_hz:g} Hz, batch {info.batch or 'dynamic'})")
            print(f"  plain ORT latency (batch 1, 1 thread): mean {lat['mean_us']:.1f} us, "
                  f"median {lat['median_us']:.1f} us, p90 {lat['p90_us']:.1f} us")
            if lat_b is not lat:
                print(f"  plain ORT latency per window at batch {lat_b['batch']}: mean {lat_b['mean_us']:.1f} us, "
                      f"median {lat_b['median_us']:.1f} us")
            print(f"  stream: {res['samples']} samples, {res['inferences']} inferences in {res['wall_s']:.2f} s "
                  f"-> real-time factor {res['realtime_factor']:.0f}x ({res['us_per_sample']:.2f} us/sample)")
            print(f"  ORT inside the stream: {res['ort_in_stream_s']:.2f} s "
                  f"({res['ort_in_stream_us_per_inference']:.1f} us/window, "
                  f"{res['windows_per_call']:.1f} windows per call)")
            print(f"  reckoner overhead: {res['overhead_s']:.2f} s = {res['overhead_pct_of_inference']:.0f}% of "
                  f"inference time ({res['overhead_us_per_sample']:.2f} us/sample); "
                  f"{res['overhead_pct_vs_plain_latency']:.0f}% vs plain latency x windows")
            print(
                f"  RSS before {r['before']:.1f} MB; after minute 1 {r['start']:.1f} MB, middle {r['middle']:.1f} MB, "
                f"end {r['end']:.1f} MB (max - start {r['max_minus_start']:+.2f} MB, "
                f"2nd half {r['second_half_growth']:+.2f} MB)"
            )
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
