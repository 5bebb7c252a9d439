"""Latency of ONNX files side by side: batch 1, one thread, interleaved rounds, the median."""
from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Mapping

import numpy as np

from ..util.runs import ort_session


def compare_latency(paths: Mapping[str, Path], runs: int = 300, window: int = 200, channels: int = 6,
                    rounds: int = 3, warmup: int = 10) -> dict[str, dict[str, float]]:
    """Batch-1, one-thread latency of each ONNX file, in interleaved rounds (fairer on a shared CPU); ms."""
    x = np.random.default_rng(0).normal(size=(1, channels, window)).astype(np.float32)
    sessions = {name: ort_session(Path(p), threads=1) for name, p in paths.items()}
    feeds = {name: {s.get_inputs()[0].name: x} for name, s in sessions.items()}
    for name, s in sessions.items():
        for _ in range(warmup):
            s.run(None, feeds[name])
    times: dict[str, list[float]] = {name: [] for name in sessions}
    per_round = max(1, runs // rounds)
    for _ in range(rounds):
        for name, s in sessions.items():
            feed = feeds[name]
            for _ in range(per_round):
                t0 = time.perf_counter()
                s.run(None, feed)
                times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: {"median_ms": statistics.median(t), "mean_ms": statistics.fmean(t),
                   "p90_ms": float(np.percentile(t, 90)), "runs": len(t)} for name, t in times.items()}
