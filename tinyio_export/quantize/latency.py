"""Latency of ONNX files side by side: batch 1, one thread, interleaved rounds, the median."""
from __future__ import annotations

import statistics
from pathlib import Path
from typing import Mapping

import numpy as np

from ..util.runs import ort_session
from ..util.timing import interleaved_times


def compare_latency(paths: Mapping[str, Path], runs: int = 300, window: int = 200, channels: int = 6,
                    rounds: int = 3, warmup: int = 10) -> dict[str, dict[str, float]]:
    """Batch-1, one-thread latency of each ONNX file, in interleaved rounds (fairer on a shared CPU); ms."""
    x = np.random.default_rng(0).normal(size=(1, channels, window)).astype(np.float32)
    sessions = {name: ort_session(Path(p), threads=1) for name, p in paths.items()}
    feeds = {name: {s.get_inputs()[0].name: x} for name, s in sessions.items()}
    calls = {name: (lambda s=s, feed=feeds[name]: s.run(None, feed)) for name, s in sessions.items()}
    seconds = interleaved_times(calls, rounds=rounds, runs_per_round=max(1, runs // rounds), warmup=warmup)
    times = {name: [t * 1e3 for t in ts] for name, ts in seconds.items()}
    return {name: {"median_ms": statistics.median(t), "mean_ms": statistics.fmean(t),
                   "p90_ms": float(np.percentile(t, 90)), "runs": len(t)} for name, t in times.items()}
