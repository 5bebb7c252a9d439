"""The windows and sequences every check runs on: real windows picked from sequences (each channel's extremes plus
a seeded sample), named edge cases at the sensors' full scales, and sequences cropped to a time budget. Shared by
verify and by the export's precision searches, so both judge the same inputs."""
from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

from tinyio_runtime.ronin import make_windows

GRAVITY = 9.80665  # standard gravity, m/s^2
ACCEL_FULL_SCALE = 16 * GRAVITY  # +-16 g, m/s^2 (156.9)
GYRO_FULL_SCALE = float(np.deg2rad(2000.0))  # +-2000 deg/s, rad/s (34.9)
WINDOW_STEP = 10  # frames between windows in trajectory checks: RoNIN's and the runtime's default step
_CANDIDATE_STEP = 50  # window spacing when picking the tensor-check windows


class NoUsableWindows(ValueError):
    """No sequence is long enough for one window."""


def edge_case_windows(window: int = 200, in_channels: int = 6) -> tuple[list[str], np.ndarray]:
    """Named edge-case windows (channels: gyro xyz rad/s, accel xyz m/s^2), float32 (E, 6, window)."""
    if in_channels != 6:
        return [], np.zeros((0, in_channels, window), np.float32)
    g, a = GYRO_FULL_SCALE, ACCEL_FULL_SCALE
    half = window // 2
    rest = np.array([0, 0, 0, 0, 0, GRAVITY])
    cases: list[tuple[str, np.ndarray]] = []

    def const(values: Sequence[float]) -> np.ndarray:
        return np.repeat(np.asarray(values, np.float64)[:, None], window, axis=1)

    def step(before: Sequence[float], after: Sequence[float]) -> np.ndarray:
        w = const(before)
        w[:, half:] = np.asarray(after, np.float64)[:, None]
        return w

    cases.append(("zeros", const([0] * 6)))
    cases.append(("accel +16 g", const([0, 0, 0, a, a, a])))
    cases.append(("accel -16 g", const([0, 0, 0, -a, -a, -a])))
    cases.append(("gyro +2000 dps", const([g, g, g, 0, 0, GRAVITY])))
    cases.append(("gyro -2000 dps", const([-g, -g, -g, 0, 0, GRAVITY])))
    cases.append(("all saturated, mixed signs", const([g, -g, g, -a, a, -a])))
    cases.append(("step: rest -> walking turn", step(rest, [0, 0, np.pi, 3.0, 1.0, GRAVITY + 2.0])))
    cases.append(("step: accel -16 g -> +16 g", step([0, 0, 0, -a, -a, -a], [0, 0, 0, a, a, a])))
    names = [n for n, _ in cases]
    return names, np.stack([w for _, w in cases]).astype(np.float32)


def select_windows(sequences: Sequence[Any], window: int, count: int, seed: int) -> tuple[np.ndarray, dict[str, Any]]:
    """A fixed set of real windows: those holding each channel's min and max, plus a seeded sample."""
    parts = [make_windows(seq, window, _CANDIDATE_STEP)[0] for seq in sequences]
    parts = [p for p in parts if len(p)]
    if not parts:
        raise NoUsableWindows(f"no sequence is longer than one window ({window} frames)")
    pool = np.concatenate(parts)
    extremes = sorted(
        {int(i) for i in np.argmax(pool.max(axis=2), axis=0)} | {int(i) for i in np.argmin(pool.min(axis=2), axis=0)}
    )
    rest = np.setdiff1d(np.arange(len(pool)), extremes)
    rng = np.random.default_rng(seed)
    sample = rng.choice(rest, size=min(max(count - len(extremes), 0), len(rest)), replace=False) if len(rest) else rest
    chosen = np.array(sorted(set(extremes) | {int(i) for i in sample}), dtype=np.int64)
    x = np.ascontiguousarray(pool[chosen], dtype=np.float32)
    info = {
        "windows": int(len(x)), "seed": seed, "candidate_step_frames": _CANDIDATE_STEP, "candidates": int(len(pool)),
        "channel_min": x.min(axis=(0, 2)).round(4).tolist(), "channel_max": x.max(axis=(0, 2)).round(4).tolist(),
        "description": f"{len(extremes)} windows holding each channel's min/max plus a sample (seed {seed}) "
                       f"of the windows every {_CANDIDATE_STEP} frames of {len(sequences)} sequences",
    }
    return x, info


def crop_sequences(sequences: Sequence[Any], seconds: float, window: int) -> list[Any]:
    """About `seconds` of data in all: up to seconds/45 sequences, evenly spread, each cropped to an equal share."""
    usable = [s for s in sequences if s.n_frames > window + 2 * WINDOW_STEP]
    if not usable or seconds <= 0:
        return []
    n = max(1, min(len(usable), int(seconds // 45) or 1))
    picks = [usable[i] for i in sorted({int(round(v)) for v in np.linspace(0, len(usable) - 1, n)})]
    share = seconds / len(picks)
    out = []
    for seq in picks:
        rate = (seq.n_frames - 1) / max(seq.duration, 1e-9)
        frames = max(window + 2 * WINDOW_STEP + 1, int(round(share * rate)))
        out.append(_crop(seq, frames) if frames < seq.n_frames else seq)
    return out


def _crop(seq: Any, frames: int) -> Any:
    changes = {}
    for f in dataclasses.fields(seq):
        value = getattr(seq, f.name)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and len(value) == seq.n_frames:
            changes[f.name] = value[:frames].copy()
    return dataclasses.replace(seq, **changes)
