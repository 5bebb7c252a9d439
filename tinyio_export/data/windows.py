"""Training windows over RoNIN-layout sequences, gathered lazily (no copy of every window in memory)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tinyio_runtime.ronin import RoninSequence, load_sequences, window_starts


@dataclass
class WindowSet:
    """Per-sequence features (N, 6) and velocity targets, plus an index of (sequence, start frame)."""

    features: list[np.ndarray]  # float32 (N_i, 6)
    targets: list[np.ndarray]  # float32 (N_i - window, 2)
    index: np.ndarray  # int64 (M, 2): sequence number, start frame
    window: int
    names: list[str]

    def __len__(self) -> int:
        return len(self.index)

    def batch(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Windows (B, 6, window) float32 and targets (B, 2) for the given index rows."""
        x = np.empty((len(rows), self.window, 6), dtype=np.float32)
        y = np.empty((len(rows), 2), dtype=np.float32)
        for k, (seq, start) in enumerate(self.index[rows]):
            x[k] = self.features[seq][start:start + self.window]
            y[k] = self.targets[seq][start]
        return x.transpose(0, 2, 1), y


def window_set(sequences: list[RoninSequence], window: int = 200, step: int = 10) -> WindowSet:
    """Index every RoNIN window (start frames 0, step, … < N - window) of the sequences."""
    features, targets, index = [], [], []
    for i, seq in enumerate(sequences):
        starts = window_starts(len(seq.ts), window, step)
        features.append(seq.features.astype(np.float32))
        targets.append(seq.targets(window).astype(np.float32))
        index.append(np.stack([np.full(len(starts), i), starts], axis=1))
    idx = np.concatenate(index).astype(np.int64) if index else np.zeros((0, 2), np.int64)
    return WindowSet(features, targets, idx, window, [s.name for s in sequences])


def load_window_set(root: str | os.PathLike, window: int = 200, step: int = 10) -> WindowSet:
    return window_set(load_sequences(Path(root)), window, step)


def rotate_horizontally(x: np.ndarray, y: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RoNIN's random horizontal rotation: rotate the xy of gyro, accel and velocity by one yaw per window."""
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    x = x.copy()
    for ch in (0, 3):  # gyro xy, accel xy
        gx, gy = x[:, ch].copy(), x[:, ch + 1].copy()
        x[:, ch], x[:, ch + 1] = c * gx - s * gy, s * gx + c * gy
    vx, vy = y[:, 0].copy(), y[:, 1].copy()
    y = np.stack([c[:, 0] * vx - s[:, 0] * vy, s[:, 0] * vx + c[:, 0] * vy], axis=1).astype(np.float32)
    return x.astype(np.float32), y


def concat_window_sets(sets: list[WindowSet]) -> WindowSet:
    """One WindowSet over several (same window length), e.g. simulated and real walks mixed."""
    sets = [s for s in sets if len(s.features)]
    if not sets:
        raise ValueError("no windows to concatenate")
    window = sets[0].window
    if any(s.window != window for s in sets):
        raise ValueError("window sets of different window lengths cannot be mixed")
    features, targets, index, names, offset = [], [], [], [], 0
    for s in sets:
        features += s.features
        targets += s.targets
        names += s.names
        index.append(s.index + np.array([offset, 0]))
        offset += len(s.features)
    return WindowSet(features, targets, np.concatenate(index), window, names)
