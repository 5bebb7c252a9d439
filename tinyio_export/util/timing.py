"""Latency measured the one way this project measures it: every model a little in each round, interleaved."""
from __future__ import annotations

import time
from typing import Any, Callable, Mapping


def interleaved_times(calls: Mapping[str, Callable[[], Any]], *, rounds: int, runs_per_round: int,
                      warmup: int) -> dict[str, list[float]]:
    """Wall times (seconds) of each call: `warmup` untimed calls each, then `rounds` rounds in which every call
    runs `runs_per_round` times. On a shared machine the load changes during a measurement (the first model
    timed after an export can read 3 x slower than the same one later); interleaving gives every model the same
    conditions."""
    for call in calls.values():
        for _ in range(warmup):
            call()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, call in calls.items():
            for _ in range(runs_per_round):
                start = time.perf_counter()
                call()
                times[name].append(time.perf_counter() - start)
    return times
