"""Calibration data for quantization: windows of RoNIN-layout sequences, and the reader ONNX Runtime takes."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from onnxruntime.quantization import CalibrationDataReader

from tinyio_runtime.ronin import make_windows

from ..data.check_windows import WINDOW_STEP


def calibration_windows(
    sequences: Sequence[Any], window: int = 200, step: int = WINDOW_STEP, max_windows: int = 512
) -> np.ndarray:
    """RoNIN windows of the sequences (make_windows), evenly subsampled to at most `max_windows`;
    float32 (M, 6, window)."""
    parts = [make_windows(seq, window, step)[0] for seq in sequences]
    windows = np.concatenate(parts) if parts else np.zeros((0, 6, window), np.float32)
    if len(windows) > max_windows:
        windows = windows[np.linspace(0, len(windows) - 1, max_windows).round().astype(int)]
    return np.ascontiguousarray(windows, dtype=np.float32)


class WindowReader(CalibrationDataReader):
    """A CalibrationDataReader over a window array, in batches (rewindable)."""

    def __init__(self, windows: np.ndarray, batch_size: int = 16, input_name: str = "imu") -> None:
        self.windows, self.batch_size, self.input_name = windows, int(batch_size), input_name
        self._i = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self._i >= len(self.windows):
            return None
        chunk = self.windows[self._i:self._i + self.batch_size]
        self._i += self.batch_size
        return {self.input_name: np.ascontiguousarray(chunk, dtype=np.float32)}

    def rewind(self) -> None:
        self._i = 0
